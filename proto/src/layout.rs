//! The default retail shelf: three distinct items on one board (top at z = 0.32 m), in the
//! robot base frame. Each is at most 7 cm across in y, so the open gripper can straddle it.
//!
//! The simulated world places its items here and the cloud's seeded motion library reaches
//! here, so that both agree on where the goals are until a real scene says otherwise.

use crate::msg::{Goal, Pose, StereoCamera};
use crate::vec3;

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

/// The stereo pair: 640×480, 6 cm baseline, above and behind the robot looking down at the
/// shelf and the bin, so that the operator sees the arm, the items and the drop.
pub fn default_camera() -> StereoCamera {
    look_at(
        [-0.25, -0.08, 1.05],
        [0.60, -0.12, 0.30],
        StereoCamera {
            width: 640,
            height: 480,
            fx: 520.0,
            fy: 520.0,
            cx: 320.0,
            cy: 240.0,
            baseline_m: 0.06,
            pose: Pose::at([0.0; 3]),
        },
    )
}

/// `camera` placed at `eye` with its optical axis through `target` and its image upright
/// (optical x right, y down, z forward).
pub fn look_at(eye: [f64; 3], target: [f64; 3], mut camera: StereoCamera) -> StereoCamera {
    let unit = |v: vec3::V3| vec3::scale(v, 1.0 / vec3::norm(v));
    let forward = unit(vec3::sub(target, eye));
    let right = unit(vec3::cross(forward, [0.0, 0.0, 1.0]));
    let down = vec3::cross(forward, right);
    camera.pose = Pose {
        position: eye,
        orientation: quaternion([right, down, forward]),
    };
    camera
}

/// The unit quaternion [x, y, z, w] of the rotation whose matrix has these columns
/// (Shepperd's method: the largest of the four candidates keeps the square root well away
/// from zero).
fn quaternion(columns: [[f64; 3]; 3]) -> [f64; 4] {
    let m = |r: usize, c: usize| columns[c][r];
    let trace = m(0, 0) + m(1, 1) + m(2, 2);
    let q = if trace > 0.0 {
        let s = (trace + 1.0).sqrt() * 2.0;
        [
            (m(2, 1) - m(1, 2)) / s,
            (m(0, 2) - m(2, 0)) / s,
            (m(1, 0) - m(0, 1)) / s,
            0.25 * s,
        ]
    } else if m(0, 0) > m(1, 1) && m(0, 0) > m(2, 2) {
        let s = (1.0 + m(0, 0) - m(1, 1) - m(2, 2)).sqrt() * 2.0;
        [
            0.25 * s,
            (m(0, 1) + m(1, 0)) / s,
            (m(0, 2) + m(2, 0)) / s,
            (m(2, 1) - m(1, 2)) / s,
        ]
    } else if m(1, 1) > m(2, 2) {
        let s = (1.0 + m(1, 1) - m(0, 0) - m(2, 2)).sqrt() * 2.0;
        [
            (m(0, 1) + m(1, 0)) / s,
            0.25 * s,
            (m(1, 2) + m(2, 1)) / s,
            (m(0, 2) - m(2, 0)) / s,
        ]
    } else {
        let s = (1.0 + m(2, 2) - m(0, 0) - m(1, 1)).sqrt() * 2.0;
        [
            (m(0, 2) + m(2, 0)) / s,
            (m(1, 2) + m(2, 1)) / s,
            0.25 * s,
            (m(1, 0) - m(0, 1)) / s,
        ]
    };
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    q.map(|v| v / n)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{project, to_optical};
    use crate::msg::Eye;

    #[test]
    fn the_default_camera_looks_at_its_target_upright() {
        let camera = default_camera();
        let target = [0.60, -0.12, 0.30];
        let [u, v] = project(&camera, Eye::Left, target).expect("in view");
        assert!((u - camera.cx).abs() < 1e-9 && (v - camera.cy).abs() < 1e-9);
        // A point above the target is higher in the image: smaller v.
        let above = project(&camera, Eye::Left, [0.60, -0.12, 0.40]).expect("in view");
        assert!(above[1] < v);
        let q = camera.pose.orientation;
        let norm = q.iter().map(|x| x * x).sum::<f64>().sqrt();
        assert!((norm - 1.0).abs() < 1e-12);
        assert!(to_optical(&camera, Eye::Left, target)[2] > 0.0, "in front");
    }
}
