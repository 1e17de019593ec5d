//! Plane geometry: segments, distances, crossings and ray casts.
//!
//! The transcendental functions come from [`proto::math`] (the pure-Rust `libm`), the same bits on
//! every machine, rather than from the platform's maths library.

use serde::{Deserialize, Serialize};

/// A wall: the segment from `a` to `b`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Segment {
    pub a: [f64; 2],
    pub b: [f64; 2],
}

impl Segment {
    pub fn new(a: [f64; 2], b: [f64; 2]) -> Segment {
        Segment { a, b }
    }

    /// Squared distance from `p` to the nearest point of the segment.
    #[inline]
    pub fn dist2_to_point(&self, p: [f64; 2]) -> f64 {
        dist2_point_segment(p, self.a, self.b)
    }

    /// Distance along the ray `origin + t * dir` (`dir` a unit vector, `t >= 0`) to the segment.
    #[inline]
    pub fn ray_hit(&self, origin: [f64; 2], dir: [f64; 2]) -> Option<f64> {
        ray_segment(origin, dir, self.a, self.b)
    }
}

/// Squared distance from `p` to the segment `a`-`b`.
///
/// When the nearest point is `a`, the result is exactly `|p - a|^2` (no rounding from the
/// projection), which the collision rules rely on.
#[inline]
pub fn dist2_point_segment(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
    let (px, py) = (p[0] - a[0], p[1] - a[1]);
    let len2 = ex * ex + ey * ey;
    let t = if len2 > 0.0 {
        ((px * ex + py * ey) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let (dx, dy) = (px - t * ex, py - t * ey);
    dx * dx + dy * dy
}

#[inline]
fn cross(ax: f64, ay: f64, bx: f64, by: f64) -> f64 {
    ax * by - ay * bx
}

/// Whether the segments `p1`-`p2` and `q1`-`q2` cross at a point inside both (a proper crossing:
/// segments that only touch, or lie on one line, do not count).
#[inline]
pub fn segments_cross(p1: [f64; 2], p2: [f64; 2], q1: [f64; 2], q2: [f64; 2]) -> bool {
    let (qx, qy) = (q2[0] - q1[0], q2[1] - q1[1]);
    let d1 = cross(qx, qy, p1[0] - q1[0], p1[1] - q1[1]);
    let d2 = cross(qx, qy, p2[0] - q1[0], p2[1] - q1[1]);
    if !((d1 > 0.0 && d2 < 0.0) || (d1 < 0.0 && d2 > 0.0)) {
        return false;
    }
    let (px, py) = (p2[0] - p1[0], p2[1] - p1[1]);
    let d3 = cross(px, py, q1[0] - p1[0], q1[1] - p1[1]);
    let d4 = cross(px, py, q2[0] - p1[0], q2[1] - p1[1]);
    (d3 > 0.0 && d4 < 0.0) || (d3 < 0.0 && d4 > 0.0)
}

/// Squared distance between the segments `p1`-`p2` and `q1`-`q2` (0 when they cross).
#[inline]
pub fn dist2_segments(p1: [f64; 2], p2: [f64; 2], q1: [f64; 2], q2: [f64; 2]) -> f64 {
    if segments_cross(p1, p2, q1, q2) {
        return 0.0;
    }
    dist2_point_segment(p1, q1, q2)
        .min(dist2_point_segment(p2, q1, q2))
        .min(dist2_point_segment(q1, p1, p2))
        .min(dist2_point_segment(q2, p1, p2))
}

/// Distance `t >= 0` along the ray `origin + t * dir` (`dir` a unit vector) to the segment
/// `a`-`b`; `None` when the ray misses it or runs parallel to it.
#[inline]
pub fn ray_segment(origin: [f64; 2], dir: [f64; 2], a: [f64; 2], b: [f64; 2]) -> Option<f64> {
    let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
    let denom = cross(dir[0], dir[1], ex, ey);
    if denom == 0.0 {
        return None;
    }
    let (ax, ay) = (a[0] - origin[0], a[1] - origin[1]);
    let t = cross(ax, ay, ex, ey) / denom;
    let u = cross(ax, ay, dir[0], dir[1]) / denom;
    if t >= 0.0 && (0.0..=1.0).contains(&u) {
        Some(t)
    } else {
        None
    }
}

/// Distance `t >= 0` along the ray `origin + t * dir` (`dir` a unit vector) to the circle of
/// centre `c` and radius `r`; 0 when the origin lies inside it, `None` when the ray misses it.
#[inline]
pub fn ray_circle(origin: [f64; 2], dir: [f64; 2], c: [f64; 2], r: f64) -> Option<f64> {
    let (cx, cy) = (c[0] - origin[0], c[1] - origin[1]);
    let oc2 = cx * cx + cy * cy;
    let r2 = r * r;
    if oc2 < r2 {
        return Some(0.0);
    }
    let tca = cx * dir[0] + cy * dir[1];
    if tca < 0.0 {
        return None;
    }
    let d2 = oc2 - tca * tca;
    if d2 > r2 {
        return None;
    }
    Some((tca - (r2 - d2).sqrt()).max(0.0))
}

pub use proto::math::{atan2, exp, sin_cos, wrap_angle};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn point_segment_and_crossing() {
        let (a, b) = ([0.0, 0.0], [2.0, 0.0]);
        assert_eq!(dist2_point_segment([1.0, 1.0], a, b), 1.0);
        assert_eq!(dist2_point_segment([-1.0, 0.0], a, b), 1.0);
        assert_eq!(dist2_point_segment([3.0, 1.0], a, b), 2.0);
        assert!(segments_cross([1.0, -1.0], [1.0, 1.0], a, b));
        assert!(!segments_cross([3.0, -1.0], [3.0, 1.0], a, b));
        assert_eq!(dist2_segments([1.0, -1.0], [1.0, 1.0], a, b), 0.0);
        assert_eq!(dist2_segments([3.0, -1.0], [3.0, 1.0], a, b), 1.0);
    }

    #[test]
    fn rays_hit_segments_and_circles() {
        let hit = ray_segment([0.0, 0.0], [1.0, 0.0], [2.0, -1.0], [2.0, 1.0]);
        assert!((hit.unwrap() - 2.0).abs() < 1e-15);
        assert_eq!(
            ray_segment([0.0, 0.0], [-1.0, 0.0], [2.0, -1.0], [2.0, 1.0]),
            None
        );
        assert_eq!(
            ray_segment([0.0, 0.0], [1.0, 0.0], [2.0, 0.5], [2.0, 1.0]),
            None
        );
        assert_eq!(
            ray_segment([0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [2.0, 1.0]),
            None
        );
        let c = ray_circle([0.0, 0.0], [1.0, 0.0], [3.0, 0.0], 0.5).unwrap();
        assert!((c - 2.5).abs() < 1e-15);
        assert_eq!(ray_circle([0.0, 0.0], [1.0, 0.0], [-3.0, 0.0], 0.5), None);
        assert_eq!(ray_circle([0.0, 0.0], [1.0, 0.0], [3.0, 0.6], 0.5), None);
        assert_eq!(
            ray_circle([0.0, 0.0], [1.0, 0.0], [0.1, 0.0], 0.5),
            Some(0.0)
        );
    }
}
