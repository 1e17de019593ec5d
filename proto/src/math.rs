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
}
