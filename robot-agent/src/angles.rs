//! Angles on the circle: differences, similarities and unit vectors (the wrap itself is
//! [`proto::math::wrap_angle`]).

use proto::math::{atan2, sin_cos, wrap_angle};
use std::f64::consts::PI;

/// Signed difference `a - b` of two angles, wrapped into [-pi, pi) by the one angle wrap
/// ([`wrap_angle`]).
#[inline]
pub fn difference(a: f64, b: f64) -> f64 {
    wrap_angle(a - b)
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
        Some(wrap_angle(atan2(v[1], v[0])))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn similarity_is_symmetric_and_bounded(a in -PI..PI, b in -PI..PI) {
            let s = similarity(a, b);
            prop_assert!((0.0..=1.0).contains(&s));
            prop_assert!((s - similarity(b, a)).abs() < 1e-12);
        }
    }

    #[test]
    fn difference_of_angles_in_range_is_one_fold_up_to_the_sign_of_pi() {
        // The single fold the brain used before the one wrap: +pi possible where the wrap gives
        // -pi; the magnitudes (all the brain reads) are the same bits.
        let fold = |a: f64, b: f64| {
            let d = a - b;
            if d >= PI {
                d - std::f64::consts::TAU
            } else if d < -PI {
                d + std::f64::consts::TAU
            } else {
                d
            }
        };
        let below_pi = f64::from_bits(PI.to_bits() - 1);
        let edges = [
            -PI,
            below_pi,
            0.0,
            -0.0,
            1e-300,
            -1e-300,
            PI / 2.0,
            -PI / 2.0,
        ];
        for a in edges {
            for b in edges {
                assert_eq!(difference(a, b).abs().to_bits(), fold(a, b).abs().to_bits());
                assert!((-PI..PI).contains(&difference(a, b)));
            }
        }
        let mut x = 0.123_456_789_f64;
        for _ in 0..100_000 {
            // A cheap deterministic walk over [-pi, pi).
            x = (x * 9301.0 + 0.49297).fract();
            let (a, b) = (-PI + 2.0 * PI * x, -PI + 2.0 * PI * (1.0 - x * x));
            let (a, b) = (a.min(below_pi), b.min(below_pi));
            assert_eq!(difference(a, b).abs().to_bits(), fold(a, b).abs().to_bits());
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
