//! The cloud crate's integration tests, one binary (each test binary links the whole dependency tree).

mod bounded;
mod predict;
mod store;
