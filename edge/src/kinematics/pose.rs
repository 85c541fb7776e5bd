//! Between the wire's poses and the isometries the kinematics computes with.

use atmas_proto::msg::Pose;
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};

/// A wire pose as an isometry; the quaternion is normalised, as a wire pose's is only checked
/// to be near unit length.
pub(crate) fn isometry(pose: &Pose) -> Isometry3<f64> {
    let [x, y, z, w] = pose.orientation;
    Isometry3::from_parts(
        Translation3::from(Vector3::from(pose.position)),
        UnitQuaternion::new_normalize(Quaternion::new(w, x, y, z)),
    )
}

/// An isometry as a wire pose (quaternion x, y, z, w).
pub(crate) fn pose(iso: &Isometry3<f64>) -> Pose {
    let r = iso.rotation.coords;
    Pose {
        position: iso.translation.vector.into(),
        orientation: [r.x, r.y, r.z, r.w],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pose_goes_there_and_back() {
        let half = std::f64::consts::FRAC_1_SQRT_2;
        let wire = Pose {
            position: [0.1, -0.2, 0.3],
            orientation: [0.0, 0.0, half, half],
        };
        let back = pose(&isometry(&wire));
        for (a, b) in back.position.iter().zip(&wire.position) {
            assert!((a - b).abs() < 1e-12);
        }
        for (a, b) in back.orientation.iter().zip(&wire.orientation) {
            assert!((a - b).abs() < 1e-12);
        }
        // Near unit, as the wire allows: normalised.
        let loose = Pose {
            orientation: [0.0, 0.0, 0.0, 1.0005],
            ..wire
        };
        assert_eq!(pose(&isometry(&loose)).orientation, [0.0, 0.0, 0.0, 1.0]);
    }
}
