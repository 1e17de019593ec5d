//! The transcendental functions every crate uses, from the pure-Rust `libm`: the same bits on
//! every machine, which the platform's maths library does not promise. A swarm is chaotic: one
//! differing last bit and two machines' runs drift apart within a few thousand ticks.

/// Sine and cosine of `x`.
#[inline]
pub fn sin_cos(x: f64) -> (f64, f64) {
    libm::sincos(x)
}

/// Four-quadrant arc tangent of `y / x`, in [-pi, pi].
#[inline]
pub fn atan2(y: f64, x: f64) -> f64 {
    libm::atan2(y, x)
}

/// e^x.
#[inline]
pub fn exp(x: f64) -> f64 {
    libm::exp(x)
}

/// Natural logarithm.
#[inline]
pub fn ln(x: f64) -> f64 {
    libm::log(x)
}

/// Wraps an angle (radians) into the half-open interval [-pi, pi): the one angle wrap of every
/// crate (headings, turns, azimuths, differences of angles).
///
/// Edge cases, all tested:
/// - an angle already in [-pi, pi) is returned unchanged, bit for bit (-0.0 stays -0.0);
/// - pi, and every odd multiple of pi, gives -pi (pi and -pi are one direction; -pi is kept);
/// - elsewhere `a - 2 pi floor((a + pi) / (2 pi))`, folded once more if rounding lands on pi,
///   and -pi if rounding leaves it a hair outside the interval: the result is always in
///   [-pi, pi) for a finite input, however large;
/// - a NaN or infinite input gives NaN.
#[inline]
pub fn wrap_angle(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    if (-PI..PI).contains(&a) {
        return a;
    }
    if !a.is_finite() {
        return f64::NAN;
    }
    // Whole turns to take off: floor((a + pi) / 2 pi). Within one turn of the interval that is
    // exactly 1 or -1 (a + pi is then exact and the quotient far from the next integer), so the
    // division and the floor (a library call on baseline x86-64) are skipped with the same bits.
    let turns = if (PI..TAU).contains(&a) {
        1.0
    } else if (-TAU..-PI).contains(&a) {
        -1.0
    } else {
        ((a + PI) / TAU).floor()
    };
    let mut r = a - TAU * turns;
    if r >= PI {
        r -= TAU;
    }
    // Rounding can leave r a hair outside; both ends then stand for the angle pi.
    if !(-PI..PI).contains(&r) {
        r = -PI;
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn agrees_with_std_to_rounding() {
        for i in -1000..1000 {
            let x = i as f64 * 0.0137;
            let (s, c) = sin_cos(x);
            assert!((s - x.sin()).abs() < 1e-15 && (c - x.cos()).abs() < 1e-15);
            assert!((atan2(x, 0.7) - x.atan2(0.7)).abs() < 1e-15);
            assert!((exp(x * 0.1) - (x * 0.1).exp()).abs() < 1e-15 * (x * 0.1).exp());
        }
        assert!((ln(2.0) - std::f64::consts::LN_2).abs() < 1e-16);
    }

    use proptest::prelude::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use std::f64::consts::{PI, TAU};

    #[test]
    fn wrap_angle_lands_in_range() {
        let mut rng = ChaCha8Rng::seed_from_u64(10);
        for _ in 0..100_000 {
            let a: f64 = rng.random_range(-1e4..1e4);
            let w = wrap_angle(a);
            assert!((-PI..PI).contains(&w), "wrap({a}) = {w}");
            let (s1, c1) = (a.sin(), a.cos());
            let (s2, c2) = (w.sin(), w.cos());
            assert!((s1 - s2).abs() < 1e-9 && (c1 - c2).abs() < 1e-9);
        }
        assert_eq!(wrap_angle(PI), -PI);
        assert_eq!(wrap_angle(-PI), -PI);
        assert_eq!(wrap_angle(3.0 * PI), -PI);
        for a in [1e300, -1e300, f64::MAX] {
            assert!((-PI..PI).contains(&wrap_angle(a)));
        }
        assert!(wrap_angle(f64::NAN).is_nan());
    }

    #[test]
    fn wrap_angle_edge_cases() {
        let below_pi = f64::from_bits(PI.to_bits() - 1);
        let above_minus_pi = f64::from_bits((-PI).to_bits() - 1);
        let below_minus_pi = f64::from_bits((-PI).to_bits() + 1);
        // In range: unchanged, bit for bit.
        for a in [
            0.0,
            -0.0,
            1.0,
            -1.0,
            -PI,
            below_pi,
            above_minus_pi,
            1e-300,
            -1e-300,
        ] {
            assert_eq!(wrap_angle(a).to_bits(), a.to_bits(), "{a:e}");
        }
        // pi and its odd multiples (as far as floats hold them) are -pi.
        assert_eq!(wrap_angle(PI), -PI);
        assert_eq!(wrap_angle(-3.0 * PI), -PI);
        assert_eq!(wrap_angle(5.0 * PI), -PI);
        // Just outside either end.
        let w = wrap_angle(below_minus_pi);
        assert!((-PI..PI).contains(&w) && (w - PI).abs() < 1e-15, "{w:e}");
        let w = wrap_angle(f64::from_bits(PI.to_bits() + 1));
        assert!((-PI..PI).contains(&w) && (w + PI).abs() < 1e-15, "{w:e}");
        // Whole turns.
        assert_eq!(wrap_angle(TAU), 0.0);
        assert_eq!(wrap_angle(-TAU), 0.0);
        assert!((wrap_angle(TAU + 0.5) - 0.5).abs() < 1e-15);
        // Non-finite.
        assert!(wrap_angle(f64::NAN).is_nan());
        assert!(wrap_angle(f64::INFINITY).is_nan());
        assert!(wrap_angle(f64::NEG_INFINITY).is_nan());
        // Huge finite values stay in range.
        for a in [f64::MAX, f64::MIN, 1e17, -1e17, 4.5e15] {
            assert!((-PI..PI).contains(&wrap_angle(a)), "{a:e}");
        }
    }

    /// The wrap as first written (world-server's), without the shortcut for one turn.
    fn wrap_by_formula(a: f64) -> f64 {
        if (-PI..PI).contains(&a) {
            return a;
        }
        if !a.is_finite() {
            return f64::NAN;
        }
        let mut r = a - TAU * ((a + PI) / TAU).floor();
        if r >= PI {
            r -= TAU;
        }
        if !(-PI..PI).contains(&r) {
            r = -PI;
        }
        r
    }

    #[test]
    fn the_one_turn_shortcut_gives_the_formulas_bits() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let edges = [PI, TAU, -PI, -TAU, 3.0 * PI, -3.0 * PI];
        // The floats next to the ends of the shortcut's ranges, on both sides.
        for edge in edges {
            for k in 0..64 {
                for a in [
                    f64::from_bits(edge.to_bits() + k),
                    f64::from_bits(edge.to_bits() - k),
                ] {
                    assert_eq!(
                        wrap_angle(a).to_bits(),
                        wrap_by_formula(a).to_bits(),
                        "{a:e}"
                    );
                }
            }
        }
        for _ in 0..1_000_000 {
            let a: f64 = rng.random_range(-2.0 * TAU..2.0 * TAU);
            assert_eq!(
                wrap_angle(a).to_bits(),
                wrap_by_formula(a).to_bits(),
                "{a:e}"
            );
        }
    }

    proptest! {
        #[test]
        fn wrap_lands_in_range_and_keeps_the_direction(a in -100.0f64..100.0) {
            let w = wrap_angle(a);
            prop_assert!((-PI..PI).contains(&w));
            prop_assert!((w.cos() - a.cos()).abs() < 1e-9 && (w.sin() - a.sin()).abs() < 1e-9);
        }

        #[test]
        fn wrap_is_idempotent(a in proptest::num::f64::NORMAL) {
            let w = wrap_angle(a);
            prop_assert_eq!(wrap_angle(w).to_bits(), w.to_bits());
        }
    }
}
