//! Kinematics: the robot's body as a serial chain and the solvers over it.
//!
//! A [`chain`] is read from a URDF and answers forward kinematics and the Jacobian; [`ik`]
//! solves for a pose without allocating; [`geometry`] holds the collision primitives the
//! chain's links are made of and the one test the simulated world asks of them; [`pose`]
//! converts between the wire's poses and isometries. Nothing here
//! knows about commands, time or the bus: control and the simulator both build on it.

pub(crate) mod chain;
pub(crate) mod geometry;
pub(crate) mod ik;
pub(crate) mod pose;
