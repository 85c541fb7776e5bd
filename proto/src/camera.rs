//! Pinhole projection through a [`StereoCamera`]: where a point of the robot base frame
//! appears in either eye's image.
//!
//! Every node shares this one definition: the edge renders its simulated frames with it and
//! the operator draws its markers over those frames with it, so both agree to the pixel.
//!
//! Pixel coordinates have the image's top-left corner at (0, 0), x to the right and y down;
//! pixel (i, j) covers [i, i + 1) × [j, j + 1), so its centre is at (i + 0.5, j + 0.5).
//!
//! ```
//! use atmas_proto::camera::{disparity, project};
//! use atmas_proto::msg::{Eye, Pose, StereoCamera};
//!
//! let camera = StereoCamera {
//!     width: 640,
//!     height: 480,
//!     fx: 500.0,
//!     fy: 500.0,
//!     cx: 320.0,
//!     cy: 240.0,
//!     baseline_m: 0.06,
//!     pose: Pose::at([0.0; 3]),
//! };
//! // Two metres straight ahead of the left eye.
//! let left = project(&camera, Eye::Left, [0.0, 0.0, 2.0]).expect("in front");
//! let right = project(&camera, Eye::Right, [0.0, 0.0, 2.0]).expect("in front");
//! assert_eq!(left, [320.0, 240.0]);
//! assert!((left[0] - right[0] - disparity(&camera, 2.0)).abs() < 1e-9);
//! assert_eq!(project(&camera, Eye::Left, [0.0, 0.0, -1.0]), None);
//! ```

use crate::msg::{Eye, StereoCamera};

/// Closer than this along the optical axis a point does not project (m): the division by
/// depth would blow up, and no real lens focuses there.
pub const MIN_DEPTH_M: f64 = 1e-6;

/// `point_base`, a point of the robot base frame, in `eye`'s optical frame (x right, y down,
/// z forward), metres.
pub fn to_optical(camera: &StereoCamera, eye: Eye, point_base: [f64; 3]) -> [f64; 3] {
    let t = camera.pose.position;
    let d = [
        point_base[0] - t[0],
        point_base[1] - t[1],
        point_base[2] - t[2],
    ];
    let [x, y, z, w] = camera.pose.orientation;
    // The pose rotates optical into base coordinates; its conjugate rotates back.
    let mut p = rotate([-x, -y, -z, w], d);
    if eye == Eye::Right {
        p[0] -= camera.baseline_m;
    }
    p
}

/// Where `point_base` appears in `eye`'s image, in pixel coordinates; `None` when it is not
/// in front of the camera or the result is not finite. Points outside the image still
/// project, to coordinates outside `0..width` × `0..height`.
pub fn project(camera: &StereoCamera, eye: Eye, point_base: [f64; 3]) -> Option<[f64; 2]> {
    let [x, y, z] = to_optical(camera, eye, point_base);
    if z.is_nan() || z < MIN_DEPTH_M {
        return None;
    }
    let pixel = [camera.fx * x / z + camera.cx, camera.fy * y / z + camera.cy];
    pixel.iter().all(|c| c.is_finite()).then_some(pixel)
}

/// Depth of `point_base`: its distance in front of the cameras along their optical axis, m.
/// Both eyes share it, as the right one is displaced along the image's x axis only.
pub fn depth(camera: &StereoCamera, point_base: [f64; 3]) -> f64 {
    to_optical(camera, Eye::Left, point_base)[2]
}

/// How far left in the right image a point at `depth_m` appears compared with the left one,
/// pixels: fx · baseline / depth.
pub fn disparity(camera: &StereoCamera, depth_m: f64) -> f64 {
    camera.fx * camera.baseline_m / depth_m
}

/// `v` rotated by the unit quaternion `q` = [x, y, z, w]: v + 2w(u × v) + 2u × (u × v) with
/// u the quaternion's vector part.
pub fn rotate(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    let u = [q[0], q[1], q[2]];
    let uv = crate::vec3::cross(u, v);
    let uuv = crate::vec3::cross(u, uv);
    std::array::from_fn(|i| v[i] + 2.0 * (q[3] * uv[i] + uuv[i]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::Pose;

    /// A camera 1 m above the origin looking straight down, turned half about base x: optical
    /// x is base x, optical y base −y, optical z base −z.
    fn looking_down() -> StereoCamera {
        StereoCamera {
            width: 640,
            height: 480,
            fx: 520.0,
            fy: 510.0,
            cx: 321.0,
            cy: 239.0,
            baseline_m: 0.06,
            pose: Pose {
                position: [0.0, 0.0, 1.0],
                orientation: [1.0, 0.0, 0.0, 0.0],
            },
        }
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-9
    }

    #[test]
    fn a_point_on_the_optical_axis_lands_on_the_principal_point() {
        let camera = looking_down();
        let p = project(&camera, Eye::Left, [0.0, 0.0, 0.2]).expect("in front");
        assert!(close(p[0], camera.cx) && close(p[1], camera.cy), "{p:?}");
        assert!(close(depth(&camera, [0.0, 0.0, 0.2]), 0.8));
        // The right eye's axis runs parallel, one baseline along base x.
        let p = project(&camera, Eye::Right, [0.06, 0.0, 0.5]).expect("in front");
        assert!(close(p[0], camera.cx) && close(p[1], camera.cy), "{p:?}");
    }

    #[test]
    fn the_rotation_maps_base_axes_to_image_axes() {
        let camera = looking_down();
        // Base +x is image right, base +y is image up (optical −y).
        let right = project(&camera, Eye::Left, [0.1, 0.0, 0.0]).expect("in front");
        assert!(close(right[0], camera.cx + 52.0) && close(right[1], camera.cy));
        let up = project(&camera, Eye::Left, [0.0, 0.1, 0.0]).expect("in front");
        assert!(close(up[0], camera.cx) && close(up[1], camera.cy - 51.0));
    }

    #[test]
    fn the_right_image_is_shifted_left_by_the_disparity() {
        let camera = looking_down();
        for point in [[0.1, -0.2, 0.3], [-0.3, 0.1, -0.5], [0.0, 0.0, 0.9]] {
            let l = project(&camera, Eye::Left, point).expect("in front");
            let r = project(&camera, Eye::Right, point).expect("in front");
            let d = disparity(&camera, depth(&camera, point));
            assert!(close(l[0] - r[0], d), "{l:?} {r:?} {d}");
            assert!(close(l[1], r[1]));
        }
    }

    #[test]
    fn points_behind_or_at_the_camera_or_not_finite_do_not_project() {
        let camera = looking_down();
        assert_eq!(project(&camera, Eye::Left, [0.0, 0.0, 1.5]), None);
        assert_eq!(project(&camera, Eye::Left, [0.0, 0.0, 1.0]), None);
        assert_eq!(project(&camera, Eye::Right, [0.0, 0.0, 1.5]), None);
        assert_eq!(project(&camera, Eye::Left, [f64::NAN, 0.0, 0.0]), None);
        assert_eq!(project(&camera, Eye::Left, [f64::INFINITY, 0.0, 0.0]), None);
    }
}
