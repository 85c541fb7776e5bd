//! The operator crate's integration tests, one binary (each test binary links the whole dependency tree).

mod console;
mod markers;
mod node;
