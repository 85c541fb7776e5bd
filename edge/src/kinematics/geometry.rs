//! Collision primitives and the one question the world asks of them: does a robot part touch
//! an axis-aligned obstacle?
//!
//! Robot parts are spheres, capsules (URDF cylinders, whose ends the shipped descriptions
//! already round with spheres) and oriented boxes; obstacles (shelf boards and walls, the bin,
//! the items) are axis-aligned boxes in the robot base frame.

use atmas_proto::msg::Cuboid;
use nalgebra::{Isometry3, Point3, Vector3};

/// A solid in its own frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// A ball about the origin.
    Sphere {
        /// Radius, m.
        radius: f64,
    },
    /// A segment along z from `-half_length` to `half_length`, swept by a ball.
    Capsule {
        /// Radius, m.
        radius: f64,
        /// Half the segment's length, m.
        half_length: f64,
    },
    /// A box about the origin.
    Box {
        /// Half the size along x, y, z, m.
        half: [f64; 3],
    },
}

impl Shape {
    /// Radius of the smallest ball about the shape's origin that holds it.
    pub fn bounding_radius(&self) -> f64 {
        match *self {
            Shape::Sphere { radius } => radius,
            Shape::Capsule {
                radius,
                half_length,
            } => radius + half_length,
            Shape::Box { half } => {
                (half[0] * half[0] + half[1] * half[1] + half[2] * half[2]).sqrt()
            }
        }
    }
}

/// A shape placed in the robot base frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Solid {
    /// The shape.
    pub shape: Shape,
    /// Its frame in the base frame.
    pub pose: Isometry3<f64>,
}

/// An axis-aligned box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    /// Lowest corner.
    pub min: Vector3<f64>,
    /// Highest corner.
    pub max: Vector3<f64>,
}

impl Aabb {
    /// The box of a scene cuboid.
    pub fn of(c: &Cuboid) -> Self {
        Self::around(c.center, c.half_extents)
    }

    /// The box with `center` and half sizes `half`.
    pub fn around(center: [f64; 3], half: [f64; 3]) -> Self {
        let (c, h) = (Vector3::from(center), Vector3::from(half));
        Self {
            min: c - h,
            max: c + h,
        }
    }

    /// The box grown by `margin` on every side.
    pub fn inflated(&self, margin: f64) -> Self {
        let m = Vector3::repeat(margin);
        Self {
            min: self.min - m,
            max: self.max + m,
        }
    }

    /// Centre.
    pub fn center(&self) -> Vector3<f64> {
        0.5 * (self.min + self.max)
    }

    /// Half sizes.
    pub fn half(&self) -> Vector3<f64> {
        0.5 * (self.max - self.min)
    }

    /// Whether `p` is inside or on the boundary.
    pub fn contains(&self, p: &Vector3<f64>) -> bool {
        (0..3).all(|i| p[i] >= self.min[i] && p[i] <= self.max[i])
    }

    /// Distance from `p` to the box (0 inside).
    pub fn distance(&self, p: &Vector3<f64>) -> f64 {
        let mut d2 = 0.0;
        for i in 0..3 {
            let excess = (self.min[i] - p[i]).max(p[i] - self.max[i]).max(0.0);
            d2 += excess * excess;
        }
        d2.sqrt()
    }
}

impl Solid {
    /// Whether the solid touches or overlaps `obstacle`.
    pub fn touches(&self, obstacle: &Aabb) -> bool {
        // Most bodies are nowhere near most obstacles; the bounding ball says so cheaply.
        if obstacle.distance(&self.pose.translation.vector) > self.shape.bounding_radius() {
            return false;
        }
        match self.shape {
            Shape::Sphere { radius } => obstacle.distance(&self.pose.translation.vector) <= radius,
            Shape::Capsule {
                radius,
                half_length,
            } => {
                let axis = self.pose.rotation * Vector3::z() * half_length;
                let c = self.pose.translation.vector;
                segment_distance(&(c - axis), &(c + axis), obstacle) <= radius
            }
            Shape::Box { half } => box_touches(&self.pose, &Vector3::from(half), obstacle),
        }
    }

    /// A point inside the solid, for drawing and reporting.
    pub fn center(&self) -> Point3<f64> {
        Point3::from(self.pose.translation.vector)
    }
}

/// The distance from the segment `a`–`b` to `obstacle`.
///
/// The distance from a point to a convex set is convex along any line, so a golden-section
/// search over the segment finds its minimum; 40 steps shrink the bracket below 1e-8 of the
/// segment's length.
fn segment_distance(a: &Vector3<f64>, b: &Vector3<f64>, obstacle: &Aabb) -> f64 {
    const INV_PHI: f64 = 0.618_033_988_749_894_9;
    let at = |t: f64| obstacle.distance(&(a + (b - a) * t));
    let (mut lo, mut hi) = (0.0_f64, 1.0_f64);
    let mut x1 = hi - INV_PHI * (hi - lo);
    let mut x2 = lo + INV_PHI * (hi - lo);
    let (mut f1, mut f2) = (at(x1), at(x2));
    for _ in 0..40 {
        if f1 <= f2 {
            hi = x2;
            x2 = x1;
            f2 = f1;
            x1 = hi - INV_PHI * (hi - lo);
            f1 = at(x1);
        } else {
            lo = x1;
            x1 = x2;
            f1 = f2;
            x2 = lo + INV_PHI * (hi - lo);
            f2 = at(x2);
        }
    }
    f1.min(f2).min(at(0.0)).min(at(1.0))
}

/// Separating-axis test of an oriented box against an axis-aligned one: they are apart if and
/// only if some face normal of either, or some cross product of their edges, separates them.
fn box_touches(pose: &Isometry3<f64>, half: &Vector3<f64>, obstacle: &Aabb) -> bool {
    let r = pose.rotation.to_rotation_matrix();
    let axes = [r * Vector3::x(), r * Vector3::y(), r * Vector3::z()];
    let world = [Vector3::x(), Vector3::y(), Vector3::z()];
    let d = pose.translation.vector - obstacle.center();
    let other = obstacle.half();
    let apart = |axis: Vector3<f64>| {
        let norm = axis.norm();
        // Parallel edges give a zero cross product; the face axes already cover that case.
        if norm < 1e-9 {
            return false;
        }
        let axis = axis / norm;
        let ours: f64 = (0..3).map(|i| half[i] * axes[i].dot(&axis).abs()).sum();
        let theirs: f64 = (0..3).map(|i| other[i] * axis[i].abs()).sum();
        d.dot(&axis).abs() > ours + theirs
    };
    if axes.iter().chain(&world).any(|a| apart(*a)) {
        return false;
    }
    !axes.iter().any(|a| world.iter().any(|w| apart(a.cross(w))))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn unit_box() -> Aabb {
        Aabb::around([0.0; 3], [0.5; 3])
    }

    fn at(x: f64, y: f64, z: f64, rotation: UnitQuaternion<f64>) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::new(x, y, z), rotation)
    }

    #[test]
    fn spheres_touch_within_their_radius() {
        let ball = |x| Solid {
            shape: Shape::Sphere { radius: 0.1 },
            pose: at(x, 0.0, 0.0, UnitQuaternion::identity()),
        };
        assert!(ball(0.59).touches(&unit_box()));
        assert!(!ball(0.61).touches(&unit_box()));
        // Past a corner the distance is diagonal, not per axis.
        let corner = Solid {
            shape: Shape::Sphere { radius: 0.1 },
            pose: at(0.58, 0.58, 0.0, UnitQuaternion::identity()),
        };
        assert!(!corner.touches(&unit_box()));
    }

    #[test]
    fn a_capsule_touches_along_its_whole_length() {
        // Lying along x above the box: only the middle of the segment comes near.
        let lying = |z| Solid {
            shape: Shape::Capsule {
                radius: 0.05,
                half_length: 2.0,
            },
            pose: at(
                0.0,
                0.0,
                z,
                UnitQuaternion::from_euler_angles(0.0, std::f64::consts::FRAC_PI_2, 0.0),
            ),
        };
        assert!(lying(0.549).touches(&unit_box()));
        assert!(!lying(0.551).touches(&unit_box()));
        // Standing beside the box, the end cap decides.
        let standing = Solid {
            shape: Shape::Capsule {
                radius: 0.05,
                half_length: 0.2,
            },
            pose: at(0.0, 0.0, 0.74, UnitQuaternion::identity()),
        };
        assert!(standing.touches(&unit_box()));
    }

    #[test]
    fn rotated_boxes_are_separated_only_by_a_real_gap() {
        let diamond = |x| Solid {
            shape: Shape::Box { half: [0.1; 3] },
            pose: at(
                x,
                0.0,
                0.0,
                UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_4),
            ),
        };
        let reach = 0.5 + 0.1 * std::f64::consts::SQRT_2;
        assert!(diamond(reach - 1e-3).touches(&unit_box()));
        assert!(!diamond(reach + 1e-3).touches(&unit_box()));
        // A bar turned across the diagonal, just past the corner.
        let tilted = Solid {
            shape: Shape::Box {
                half: [0.3, 0.02, 0.02],
            },
            pose: at(
                0.62,
                0.62,
                0.0,
                UnitQuaternion::from_euler_angles(0.0, 0.0, -std::f64::consts::FRAC_PI_4),
            ),
        };
        assert!(!tilted.touches(&unit_box()));
    }
}
