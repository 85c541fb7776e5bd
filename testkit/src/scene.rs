//! A scene to test against: the shipped shelf's items, no boards, a bin and a camera.

use atmas_proto::layout::shelf_goals;
use atmas_proto::msg::{Cuboid, Pose, Scene, StereoCamera};

/// The shelf's items for `robot`, with a bin beside it and a 640 × 480 stereo camera.
pub fn shelf_scene(robot: &str) -> Scene {
    Scene {
        robot: robot.into(),
        goals: shelf_goals(),
        shelf: vec![],
        bin: Cuboid {
            center: [0.42, -0.55, 0.1],
            half_extents: [0.1, 0.1, 0.1],
        },
        camera: StereoCamera {
            width: 640,
            height: 480,
            fx: 500.0,
            fy: 500.0,
            cx: 320.0,
            cy: 240.0,
            baseline_m: 0.06,
            pose: Pose::at([0.0; 3]),
        },
    }
}
