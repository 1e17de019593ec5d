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

/// `out[i] = atan2(ys[i], xs[i])` for every `i`, the same bits as [`atan2`], several at a time.
///
/// The common case (both finite and non-zero, `x` not 1, `|y/x|` between 2^-64 and 2^64) runs
/// through a copy of the `libm` routine (FreeBSD's `s_atan.c`: the same reductions, the same
/// polynomial, the same operations in the same order) written without branches on lanes of
/// [`LANES`], which the compiler turns into vector instructions; every other pair goes to
/// [`atan2`] itself. Additions, multiplications and divisions round the same in a vector lane as
/// in a scalar register (and Rust never fuses them), so the results are the same bits; a test
/// compares millions of pairs.
///
/// # Panics
/// When the three slices differ in length.
pub fn atan2_many(ys: &[f64], xs: &[f64], out: &mut [f64]) {
    assert!(
        ys.len() == xs.len() && xs.len() == out.len(),
        "atan2_many: slices differ in length"
    );
    let mut ys = ys.chunks_exact(LANES);
    let mut xs = xs.chunks_exact(LANES);
    let mut outs = out.chunks_exact_mut(LANES);
    for ((y, x), o) in (&mut ys).zip(&mut xs).zip(&mut outs) {
        let y: &[f64; LANES] = y.try_into().expect("chunk of LANES");
        let x: &[f64; LANES] = x.try_into().expect("chunk of LANES");
        let o: &mut [f64; LANES] = o.try_into().expect("chunk of LANES");
        atan2_lanes(y, x, o);
    }
    for ((&y, &x), o) in ys
        .remainder()
        .iter()
        .zip(xs.remainder())
        .zip(outs.into_remainder())
    {
        *o = atan2(y, x);
    }
}

/// How many pairs [`atan2_many`] takes at once.
pub const LANES: usize = 4;

/// Whether `atan2(y, x)` takes `libm`'s common path: both finite and non-zero, `x` not exactly
/// 1, and neither of its two extreme-ratio shortcuts (`|y/x|` above about 2^64, or below about
/// 2^-64 with `x` negative) applies; the tests below are `libm`'s own, on the high words.
#[inline]
fn atan2_common(y: f64, x: f64) -> bool {
    let ix = ((x.to_bits() >> 32) as u32) & 0x7fff_ffff;
    let iy = ((y.to_bits() >> 32) as u32) & 0x7fff_ffff;
    x.is_finite()
        && y.is_finite()
        && x != 0.0
        && y != 0.0
        && x != 1.0
        && ix.wrapping_add(64 << 20) >= iy
        && iy.wrapping_add(64 << 20) >= ix
}

#[inline]
fn atan2_lanes(y: &[f64; LANES], x: &[f64; LANES], out: &mut [f64; LANES]) {
    // libm's s_atan.c and e_atan2.c constants, by their bits (the hex words of its comments).
    const ATANHI: [f64; 4] = [
        f64::from_bits(0x3FDD_AC67_0561_BB4F), // atan(0.5) hi
        f64::from_bits(0x3FE9_21FB_5444_2D18), // atan(1.0) hi
        f64::from_bits(0x3FEF_730B_D281_F69B), // atan(1.5) hi
        f64::from_bits(0x3FF9_21FB_5444_2D18), // atan(inf) hi
    ];
    const ATANLO: [f64; 4] = [
        f64::from_bits(0x3C7A_2B7F_222F_65E2),
        f64::from_bits(0x3C81_A626_3314_5C07),
        f64::from_bits(0x3C70_0788_7AF0_CBBD),
        f64::from_bits(0x3C91_A626_3314_5C07),
    ];
    const AT: [f64; 11] = [
        f64::from_bits(0x3FD5_5555_5555_550D),
        f64::from_bits(0xBFC9_9999_9998_EBC4),
        f64::from_bits(0x3FC2_4924_9200_83FF),
        f64::from_bits(0xBFBC_71C6_FE23_1671),
        f64::from_bits(0x3FB7_45CD_C54C_206E),
        f64::from_bits(0xBFB3_B0F2_AF74_9A6D),
        f64::from_bits(0x3FB1_0D66_A0D0_3D51),
        f64::from_bits(0xBFAD_DE2D_52DE_FD9A),
        f64::from_bits(0x3FA9_7B4B_2476_0DEB),
        f64::from_bits(0xBFA2_B444_2C6A_6C2F),
        f64::from_bits(0x3F90_AD3A_E322_DA11),
    ];
    const PI: f64 = f64::from_bits(0x4009_21FB_5444_2D18);
    const PI_LO: f64 = f64::from_bits(0x3CA1_A626_3314_5C07);
    if !(0..LANES).all(|i| atan2_common(y[i], x[i])) {
        for i in 0..LANES {
            out[i] = atan2(y[i], x[i]);
        }
        return;
    }
    // r = |y / x| > 0; atan(r) by the reduction its high word selects (for a positive r,
    // comparing high words is comparing values, so the bounds are written as values).
    let bound = |high: u64| f64::from_bits(high << 32);
    let (tiny_below, plain_below) = (bound(0x3e40_0000), bound(0x3fdc_0000));
    let (half_below, one_below, three_halves_below) =
        (bound(0x3fe6_0000), bound(0x3ff3_0000), bound(0x4003_8000));
    // Both sides of every choice are computed and one is picked by a mask, without a branch:
    // which reduction a lane takes depends on its azimuth, which a branch predictor cannot know.
    let pick = |c: bool, a: f64, b: f64| {
        let m = u64::from(c).wrapping_neg();
        f64::from_bits((m & a.to_bits()) | (!m & b.to_bits()))
    };
    for i in 0..LANES {
        let r = (y[i] / x[i]).abs();
        let (c0, c1, c2, c3) = (
            r >= plain_below,
            r >= half_below,
            r >= one_below,
            r >= three_halves_below,
        );
        let num = pick(
            c3,
            -1.,
            pick(c2, r - 1.5, pick(c1, r - 1., pick(c0, 2. * r - 1., r))),
        );
        let den = pick(
            c3,
            r,
            pick(c2, 1. + 1.5 * r, pick(c1, r + 1., pick(c0, 2. + r, 1.0))),
        );
        let hi = pick(
            c3,
            ATANHI[3],
            pick(c2, ATANHI[2], pick(c1, ATANHI[1], ATANHI[0])),
        );
        let lo = pick(
            c3,
            ATANLO[3],
            pick(c2, ATANLO[2], pick(c1, ATANLO[1], ATANLO[0])),
        );
        let t = num / den;
        let z = t * t;
        let w = z * z;
        let s1 = z * (AT[0] + w * (AT[2] + w * (AT[4] + w * (AT[6] + w * (AT[8] + w * AT[10])))));
        let s2 = w * (AT[1] + w * (AT[3] + w * (AT[5] + w * (AT[7] + w * AT[9]))));
        let plain = t - t * (s1 + s2);
        let shifted = hi - (t * (s1 + s2) - lo - t);
        let a = pick(r < tiny_below, r, pick(c0, shifted, plain));
        // atan2's quadrant, 2 * sign(x) + sign(y).
        let (x_negative, y_negative) = (x[i] < 0.0, y[i] < 0.0);
        out[i] = pick(
            x_negative,
            pick(y_negative, (a - PI_LO) - PI, PI - (a - PI_LO)),
            pick(y_negative, -a, a),
        );
    }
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
    fn atan2_many_is_atan2_bit_for_bit() {
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        let mut ys = Vec::new();
        let mut xs = Vec::new();
        // Positions an azimuth is taken between (metres), ratios across every reduction of
        // atan, and arbitrary bit patterns (with their specials).
        for _ in 0..400_000 {
            ys.push(rng.random_range(-200.0..200.0));
            xs.push(rng.random_range(-200.0..200.0));
            let ratio = 10f64.powf(rng.random_range(-25.0..25.0));
            let x: f64 = rng.random_range(-3.0..3.0);
            ys.push(x * ratio * if rng.random_bool(0.5) { 1.0 } else { -1.0 });
            xs.push(x);
            ys.push(f64::from_bits(rng.random()));
            xs.push(f64::from_bits(rng.random()));
        }
        let specials = [
            0.0,
            -0.0,
            1.0,
            -1.0,
            0.4375,
            0.6875,
            1.1875,
            2.4375,
            7.0 / 16.0,
            1e-300,
            5e-324,
            1e300,
            f64::MAX,
            f64::MIN_POSITIVE,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
            std::f64::consts::PI,
        ];
        for &a in &specials {
            for &b in &specials {
                ys.push(a);
                xs.push(b);
            }
        }
        // Boundaries of the reductions, one ulp either side.
        for edge in [
            0x3e40_0000u64,
            0x3fdc_0000,
            0x3fe6_0000,
            0x3ff3_0000,
            0x4003_8000,
        ] {
            let v = f64::from_bits(edge << 32);
            for r in [
                f64::from_bits(v.to_bits() - 1),
                v,
                f64::from_bits(v.to_bits() + 1),
            ] {
                for x in [1.0, -1.0, 3.0, -0.5] {
                    ys.push(r * x);
                    xs.push(x);
                }
            }
        }
        let mut out = vec![0.0; ys.len()];
        // Odd lengths too, so that the remainder path runs.
        for len in [ys.len(), ys.len() - 1, 3, 1, 0] {
            atan2_many(&ys[..len], &xs[..len], &mut out[..len]);
            for i in 0..len {
                let want = atan2(ys[i], xs[i]);
                assert!(
                    out[i].to_bits() == want.to_bits() || (out[i].is_nan() && want.is_nan()),
                    "atan2({:e}, {:e}): {:e} against {:e}",
                    ys[i],
                    xs[i],
                    out[i],
                    want
                );
            }
        }
    }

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
