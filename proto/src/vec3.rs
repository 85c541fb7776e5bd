//! Arithmetic on 3-vectors as the messages carry them (`[f64; 3]`), for the places that need
//! a few operations and no linear-algebra types: the predictor's hot loop, the simulated
//! participant, marker geometry, the camera model.

/// A point or direction in metres, as in [`crate::msg::Pose::position`].
pub type V3 = [f64; 3];

/// a + b.
#[inline]
pub fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

/// a − b.
#[inline]
pub fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// k·a.
#[inline]
pub fn scale(a: V3, k: f64) -> V3 {
    [a[0] * k, a[1] * k, a[2] * k]
}

/// a · b.
#[inline]
pub fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// a × b.
#[inline]
pub fn cross(a: V3, b: V3) -> V3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// ‖a‖.
#[inline]
pub fn norm(a: V3) -> f64 {
    dot(a, a).sqrt()
}

/// ‖a − b‖.
#[inline]
pub fn distance(a: V3, b: V3) -> f64 {
    norm(sub(a, b))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_operations_agree_with_their_definitions() {
        let (a, b) = ([1.0, 2.0, 3.0], [-4.0, 0.5, 2.0]);
        assert_eq!(add(a, b), [-3.0, 2.5, 5.0]);
        assert_eq!(sub(a, b), [5.0, 1.5, 1.0]);
        assert_eq!(scale(a, -2.0), [-2.0, -4.0, -6.0]);
        assert_eq!(dot(a, b), -4.0 + 1.0 + 6.0);
        let c = cross(a, b);
        // Orthogonal to both, and the basis is right-handed.
        assert_eq!(dot(c, a), 0.0);
        assert_eq!(dot(c, b), 0.0);
        assert_eq!(cross([1.0, 0.0, 0.0], [0.0, 1.0, 0.0]), [0.0, 0.0, 1.0]);
        assert_eq!(norm([3.0, 4.0, 12.0]), 13.0);
        assert_eq!(distance([1.0, 1.0, 1.0], [4.0, 5.0, 1.0]), 5.0);
    }
}
