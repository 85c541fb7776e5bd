//! The proto crate's integration tests, one binary (each test binary links the whole dependency tree).

mod bounds;
mod wire;
