//! Simulation: the robot, world and stereo camera the edge runs against without hardware.
//!
//! The [`simulator`] is the default [`Driver`](crate::Driver): a kinematic arm in the shelf
//! [`world`], which counts collisions and carries the held item; [`replay`] is the driver that
//! plays back a recorded reach. The [`camera`] renders the scene through [`render`] for the
//! operator's stereo view. Control sees none of this but through the driver interface.

pub(crate) mod camera;
pub(crate) mod render;
pub(crate) mod replay;
pub(crate) mod simulator;
pub(crate) mod world;
