//! Integration tests across nodes, over real Zenoh sessions on loopback.
//!
//! One binary for every area, so the suite links once.

mod autonomy;
mod bad_input;
mod cli;
mod console;
mod harness;
mod kinematics;
mod library;
mod markers;
mod one_process;
mod play;
mod processes;
mod record;
mod ros2;
mod routing;
mod safety;
mod station;
mod study;
mod up;
mod webdriver;
mod xr;
