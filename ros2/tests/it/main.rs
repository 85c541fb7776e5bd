//! atmas-ros2 against what it must agree with: rosbags' CDR bytes and type hashes, and a second
//! Zenoh session watching the graph and the samples as a ROS 2 node would.

mod graph;
mod wire;
