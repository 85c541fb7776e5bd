//! The default retail shelf: three distinct items on one board (top at z = 0.32 m), in the
//! robot base frame. Each is at most 7 cm across in y, so the open gripper can straddle it.
//!
//! The simulated world places its items here and the cloud's seeded motion library reaches
//! here, so that both agree on where the goals are until a real scene says otherwise.

use crate::msg::{Goal, Pose};

/// Where a reach starts by default: the arm's ready pose in front of the shelf.
pub const READY: [f64; 3] = [0.30, 0.0, 0.45];

/// The three items, left to right as the camera sees them.
pub fn shelf_goals() -> Vec<Goal> {
    let item = |id, name: &str, position, size| Goal {
        id,
        name: name.into(),
        pose: Pose::at(position),
        size,
    };
    vec![
        item(1, "box", [0.62, 0.22, 0.38], [0.10, 0.06, 0.12]),
        item(2, "bottle", [0.62, 0.0, 0.40], [0.07, 0.07, 0.16]),
        item(3, "can", [0.62, -0.22, 0.36], [0.066, 0.066, 0.08]),
    ]
}
