//! Angles on the circle: wrapping, differences and unit vectors.

use proto::math::{atan2, sin_cos};
use std::f64::consts::{PI, TAU};

/// Wraps an angle into [-pi, pi).
#[inline]
pub fn wrap(angle: f64) -> f64 {
    let wrapped = angle - TAU * ((angle + PI) / TAU).floor();
    // Rounding can land exactly on +pi; fold it back.
    if wrapped >= PI {
        wrapped - TAU
    } else {
        wrapped
    }
}

/// Signed difference `a - b` of two angles already in [-pi, pi), wrapped into [-pi, pi).
#[inline]
pub fn difference(a: f64, b: f64) -> f64 {
    let d = a - b;
    if d >= PI {
        d - TAU
    } else if d < -PI {
        d + TAU
    } else {
        d
    }
}

/// The triangular similarity of MODEL.md: `1 - |wrap(d)| / pi`, 1 for equal angles, 0 for opposite.
#[inline]
pub fn similarity(a: f64, b: f64) -> f64 {
    1.0 - difference(a, b).abs() / PI
}

/// Unit vector of a heading.
#[inline]
pub fn unit(angle: f64) -> [f64; 2] {
    let (sin, cos) = sin_cos(angle);
    [cos, sin]
}

/// Heading of a vector; `None` for the zero vector.
#[inline]
pub fn heading_of(v: [f64; 2]) -> Option<f64> {
    if v[0] == 0.0 && v[1] == 0.0 {
        None
    } else {
        Some(wrap(atan2(v[1], v[0])))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn wrap_lands_in_range_and_keeps_the_direction(a in -100.0f64..100.0) {
            let w = wrap(a);
            prop_assert!((-PI..PI).contains(&w));
            prop_assert!((w.cos() - a.cos()).abs() < 1e-9 && (w.sin() - a.sin()).abs() < 1e-9);
        }

        #[test]
        fn similarity_is_symmetric_and_bounded(a in -PI..PI, b in -PI..PI) {
            let s = similarity(a, b);
            prop_assert!((0.0..=1.0).contains(&s));
            prop_assert!((s - similarity(b, a)).abs() < 1e-12);
        }
    }

    #[test]
    fn similarity_is_triangular() {
        assert_eq!(similarity(0.3, 0.3), 1.0);
        assert!((similarity(0.0, PI / 2.0) - 0.5).abs() < 1e-12);
        assert!((similarity(-PI + 0.1, PI - 0.1) - (1.0 - 0.2 / PI)).abs() < 1e-12);
        assert!(similarity(0.0, -PI).abs() < 1e-12);
    }
}
