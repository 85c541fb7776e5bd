//! The edge crate's integration tests, one binary (each test binary links the whole dependency tree).

mod camera;
mod kinematics;
mod pick;
mod safety;
mod servo;
