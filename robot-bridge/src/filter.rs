//! What the ROS side accepts, as pure functions of the bytes received: the pose and scan filters
//! (size, CDR, finiteness, frames, stamp order), the per-topic rate limit, and the counted,
//! rate-limited log of every rejection. No Zenoh here; `ros_side` feeds these from its callbacks.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use crate::msgs::{yaw_from_quaternion, CdrError, CdrMessage, LaserScan, Odometry, PoseStamped};

/// A robot's planar pose as a message gave it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StampedPose {
    /// m, in the pose source's frame.
    pub x: f64,
    pub y: f64,
    /// rad, in (-pi, pi].
    pub yaw: f64,
    /// The message's header stamp, ns since the epoch of the robot's clock.
    pub stamp_ns: u64,
    /// When the bridge received it.
    pub received: Instant,
}

/// A laser scan, its invalid readings made safe (see [`ScanFilter`]).
#[derive(Clone, Debug, PartialEq)]
pub struct Scan {
    /// rad, the first ray's angle from the robot's heading (counter-clockwise).
    pub angle_min: f64,
    /// rad between rays.
    pub angle_increment: f64,
    /// m, each in [range_min, range_max].
    pub ranges: Vec<f64>,
    pub range_max: f64,
    pub stamp_ns: u64,
    pub received: Instant,
}

/// Why a message was not taken.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RejectReason {
    /// Not valid CDR of the expected type (truncated, bad strings, trailing bytes, bad stamp or
    /// quaternion, ...).
    Malformed,
    /// Longer than the configured bound: not even decoded.
    Oversized,
    /// A NaN or infinite value where a number is needed.
    NonFinite,
    /// For another robot: its frame ids are not the ones configured.
    WrongFrame,
    /// Over the configured rate: dropped undecoded.
    Flood,
    /// Its stamp is not newer than the newest already taken (late, reordered or repeated).
    Stale,
}

impl RejectReason {
    pub const ALL: [RejectReason; 6] = [
        RejectReason::Malformed,
        RejectReason::Oversized,
        RejectReason::NonFinite,
        RejectReason::WrongFrame,
        RejectReason::Flood,
        RejectReason::Stale,
    ];

    pub fn name(self) -> &'static str {
        match self {
            RejectReason::Malformed => "malformed",
            RejectReason::Oversized => "oversized",
            RejectReason::NonFinite => "non_finite",
            RejectReason::WrongFrame => "wrong_frame",
            RejectReason::Flood => "flood",
            RejectReason::Stale => "stale",
        }
    }

    fn index(self) -> usize {
        self as usize
    }
}

/// A rejection: its reason and what exactly was wrong.
#[derive(Clone, Debug, PartialEq)]
pub struct Rejection {
    pub reason: RejectReason,
    pub detail: String,
}

impl Rejection {
    fn new(reason: RejectReason, detail: impl Into<String>) -> Rejection {
        Rejection {
            reason,
            detail: detail.into(),
        }
    }
}

impl From<CdrError> for Rejection {
    fn from(e: CdrError) -> Rejection {
        let reason = match e {
            CdrError::NonFinite { .. } => RejectReason::NonFinite,
            _ => RejectReason::Malformed,
        };
        Rejection::new(reason, e.to_string())
    }
}

/// Counts of rejected messages by reason, shared with the subscription callbacks; each
/// rejection is also logged (a `warn`, at most one per reason per second, with the number left
/// unlogged since).
#[derive(Debug, Default)]
pub struct Rejections {
    counts: [AtomicU64; 6],
    unlogged: [AtomicU64; 6],
    last_log: Mutex<[Option<Instant>; 6]>,
}

/// A snapshot of [`Rejections`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct RejectionCounts {
    pub malformed: u64,
    pub oversized: u64,
    pub non_finite: u64,
    pub wrong_frame: u64,
    pub flood: u64,
    pub stale: u64,
}

impl RejectionCounts {
    pub fn total(&self) -> u64 {
        self.malformed
            + self.oversized
            + self.non_finite
            + self.wrong_frame
            + self.flood
            + self.stale
    }
}

impl Rejections {
    /// How many were rejected for `reason`.
    pub fn count(&self, reason: RejectReason) -> u64 {
        self.counts[reason.index()].load(Ordering::Relaxed)
    }

    pub fn snapshot(&self) -> RejectionCounts {
        RejectionCounts {
            malformed: self.count(RejectReason::Malformed),
            oversized: self.count(RejectReason::Oversized),
            non_finite: self.count(RejectReason::NonFinite),
            wrong_frame: self.count(RejectReason::WrongFrame),
            flood: self.count(RejectReason::Flood),
            stale: self.count(RejectReason::Stale),
        }
    }

    /// Counts one rejection on `topic` and logs it unless this reason was logged in the last
    /// second.
    pub fn record(&self, topic: &str, rejection: &Rejection) {
        let i = rejection.reason.index();
        self.counts[i].fetch_add(1, Ordering::Relaxed);
        let now = Instant::now();
        let mut last = self.last_log.lock().unwrap_or_else(|p| p.into_inner());
        let due = last[i].is_none_or(|t| now.duration_since(t) >= Duration::from_secs(1));
        if due {
            last[i] = Some(now);
            let suppressed = self.unlogged[i].swap(0, Ordering::Relaxed);
            tracing::warn!(
                topic,
                reason = rejection.reason.name(),
                suppressed_since_last_log = suppressed,
                "rejected a message: {}",
                rejection.detail
            );
        } else {
            self.unlogged[i].fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// A token bucket: at most `rate_hz` messages a second on average, bursts of up to one second's
/// worth.
#[derive(Clone, Debug)]
pub struct RateLimiter {
    rate_hz: f64,
    tokens: f64,
    last: Option<Instant>,
}

impl RateLimiter {
    pub fn new(rate_hz: f64) -> RateLimiter {
        let rate_hz = if rate_hz.is_finite() && rate_hz > 0.0 {
            rate_hz
        } else {
            f64::INFINITY
        };
        RateLimiter {
            rate_hz,
            tokens: rate_hz.min(1e9),
            last: None,
        }
    }

    /// Takes a token at `now`; `false` when there is none (the message is over the rate).
    pub fn allow(&mut self, now: Instant) -> bool {
        if self.rate_hz.is_infinite() {
            return true;
        }
        if let Some(last) = self.last {
            let dt = now.saturating_duration_since(last).as_secs_f64();
            self.tokens = (self.tokens + dt * self.rate_hz).min(self.rate_hz.max(1.0));
        }
        self.last = Some(now);
        if self.tokens >= 1.0 {
            self.tokens -= 1.0;
            true
        } else {
            false
        }
    }
}

/// Which message carries the pose.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PoseKind {
    /// `nav_msgs/Odometry`: `header.frame_id` and `child_frame_id` are checked.
    Odometry,
    /// `geometry_msgs/PoseStamped` from a tracker: `header.frame_id` is checked.
    PoseStamped,
}

/// Turns pose messages into [`StampedPose`]s, or says why not.
#[derive(Clone, Debug)]
pub struct PoseFilter {
    pub kind: PoseKind,
    /// Expected `header.frame_id` (`None`: any).
    pub frame_id: Option<String>,
    /// Expected `child_frame_id` of an Odometry (`None`: any).
    pub child_frame_id: Option<String>,
    pub max_bytes: usize,
    newest_stamp: Option<u64>,
}

fn check_frame(what: &str, expected: &Option<String>, got: &str) -> Result<(), Rejection> {
    match expected {
        Some(e) if e != got => Err(Rejection::new(
            RejectReason::WrongFrame,
            format!("{what} is {got:?}, {e:?} expected"),
        )),
        _ => Ok(()),
    }
}

fn check_size(len: usize, max: usize) -> Result<(), Rejection> {
    if len > max {
        return Err(Rejection::new(
            RejectReason::Oversized,
            format!("{len} bytes, at most {max} accepted"),
        ));
    }
    Ok(())
}

fn stamp_nanos(t: crate::msgs::Time) -> Result<u64, Rejection> {
    t.as_nanos()
        .ok_or_else(|| Rejection::new(RejectReason::Malformed, "bad header stamp"))
}

fn check_newer(newest: &mut Option<u64>, stamp: u64) -> Result<(), Rejection> {
    if let Some(n) = *newest {
        if stamp <= n {
            return Err(Rejection::new(
                RejectReason::Stale,
                format!("stamp {stamp} ns is not after the newest taken, {n} ns"),
            ));
        }
    }
    *newest = Some(stamp);
    Ok(())
}

impl PoseFilter {
    pub fn new(
        kind: PoseKind,
        frame_id: Option<String>,
        child_frame_id: Option<String>,
        max_bytes: usize,
    ) -> PoseFilter {
        PoseFilter {
            kind,
            frame_id,
            child_frame_id,
            max_bytes,
            newest_stamp: None,
        }
    }

    /// The pose in `payload` (a full CDR payload), if it is acceptable and newer than every pose
    /// accepted before.
    pub fn accept(&mut self, payload: &[u8], received: Instant) -> Result<StampedPose, Rejection> {
        check_size(payload.len(), self.max_bytes)?;
        let (header, pose) = match self.kind {
            PoseKind::Odometry => {
                let o = Odometry::from_cdr(payload)?;
                check_frame("child_frame_id", &self.child_frame_id, &o.child_frame_id)?;
                (o.header, o.pose.pose)
            }
            PoseKind::PoseStamped => {
                let p = PoseStamped::from_cdr(payload)?;
                (p.header, p.pose)
            }
        };
        check_frame("header.frame_id", &self.frame_id, &header.frame_id)?;
        let yaw = yaw_from_quaternion(&pose.orientation)?;
        let stamp_ns = stamp_nanos(header.stamp)?;
        check_newer(&mut self.newest_stamp, stamp_ns)?;
        Ok(StampedPose {
            x: pose.position.x,
            y: pose.position.y,
            yaw,
            stamp_ns,
            received,
        })
    }
}

/// Turns `LaserScan` messages into [`Scan`]s. Readings are made safe as REP 117 reads them: `+inf`
/// or beyond `range_max` (no return) becomes `range_max`; `-inf` or below `range_min` (too
/// close) becomes `range_min`; `NaN` (no valid reading) becomes `range_max`.
#[derive(Clone, Debug)]
pub struct ScanFilter {
    pub frame_id: Option<String>,
    pub max_bytes: usize,
    newest_stamp: Option<u64>,
}

impl ScanFilter {
    pub fn new(frame_id: Option<String>, max_bytes: usize) -> ScanFilter {
        ScanFilter {
            frame_id,
            max_bytes,
            newest_stamp: None,
        }
    }

    pub fn accept(&mut self, payload: &[u8], received: Instant) -> Result<Scan, Rejection> {
        check_size(payload.len(), self.max_bytes)?;
        let s = LaserScan::from_cdr(payload)?;
        check_frame("header.frame_id", &self.frame_id, &s.header.frame_id)?;
        let stamp_ns = stamp_nanos(s.header.stamp)?;
        check_newer(&mut self.newest_stamp, stamp_ns)?;
        let (lo, hi) = (f64::from(s.range_min), f64::from(s.range_max));
        let ranges = s
            .ranges
            .iter()
            .map(|&r| {
                let r = f64::from(r);
                if r.is_nan() || r > hi {
                    hi
                } else if r < lo {
                    lo
                } else {
                    r
                }
            })
            .collect();
        Ok(Scan {
            angle_min: f64::from(s.angle_min),
            angle_increment: f64::from(s.angle_increment),
            ranges,
            range_max: hi,
            stamp_ns,
            received,
        })
    }
}

/// Whether going from `prev` to `next` needs no more than `max_speed_m_s` (by their stamps; a
/// non-increasing stamp is implausible). The world does its own check; this is for a bridge
/// that wants to drop jumps before they reach it.
pub fn plausible(prev: &StampedPose, next: &StampedPose, max_speed_m_s: f64) -> bool {
    if next.stamp_ns <= prev.stamp_ns {
        return false;
    }
    let dt = (next.stamp_ns - prev.stamp_ns) as f64 * 1e-9;
    let dist = (next.x - prev.x).hypot(next.y - prev.y);
    dist.is_finite() && dist <= max_speed_m_s * dt
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::*;

    fn odom(stamp: i32, child: &str, x: f64) -> Vec<u8> {
        Odometry {
            header: Header {
                stamp: Time {
                    sec: stamp,
                    nanosec: 0,
                },
                frame_id: "r/odom".into(),
            },
            child_frame_id: child.into(),
            pose: PoseWithCovariance {
                pose: Pose {
                    position: Vector3 { x, y: 0.0, z: 0.0 },
                    orientation: Quaternion::from_yaw(0.5),
                },
                covariance: [0.0; 36],
            },
            twist: TwistWithCovariance {
                twist: Twist::default(),
                covariance: [0.0; 36],
            },
        }
        .to_cdr()
    }

    fn filter() -> PoseFilter {
        PoseFilter::new(
            PoseKind::Odometry,
            Some("r/odom".into()),
            Some("r/base_link".into()),
            4096,
        )
    }

    #[test]
    fn each_fault_has_its_reason() {
        let now = Instant::now();
        let mut f = filter();
        let p = f.accept(&odom(5, "r/base_link", 1.0), now).unwrap();
        assert!((p.yaw - 0.5).abs() < 1e-12 && p.x == 1.0 && p.stamp_ns == 5_000_000_000);
        let reason = |f: &mut PoseFilter, b: &[u8]| f.accept(b, now).unwrap_err().reason;
        assert_eq!(
            reason(&mut f, &odom(4, "r/base_link", 1.0)),
            RejectReason::Stale
        );
        assert_eq!(
            reason(&mut f, &odom(5, "r/base_link", 1.0)),
            RejectReason::Stale
        );
        assert_eq!(
            reason(&mut f, &odom(6, "q/base_link", 1.0)),
            RejectReason::WrongFrame
        );
        assert_eq!(
            reason(&mut f, &odom(6, "r/base_link", f64::NAN)),
            RejectReason::NonFinite
        );
        assert_eq!(reason(&mut f, &[0, 1, 0, 0, 1]), RejectReason::Malformed);
        assert_eq!(reason(&mut f, &[0u8; 5000]), RejectReason::Oversized);
        assert!(f.accept(&odom(6, "r/base_link", 2.0), now).is_ok());
    }

    #[test]
    fn the_rate_limiter_drops_the_excess_of_a_flood() {
        let t0 = Instant::now();
        let mut r = RateLimiter::new(10.0);
        let allowed = (0..100).filter(|_| r.allow(t0)).count();
        assert_eq!(allowed, 10);
        assert!(r.allow(t0 + Duration::from_millis(100)));
        assert!(!r.allow(t0 + Duration::from_millis(100)));
    }

    #[test]
    fn scans_are_made_safe() {
        let s = LaserScan {
            header: Header {
                stamp: Time { sec: 1, nanosec: 0 },
                frame_id: "r/laser".into(),
            },
            angle_min: -1.0,
            angle_max: 1.0,
            angle_increment: 1.0,
            range_min: 0.1,
            range_max: 4.0,
            ranges: vec![f32::INFINITY, f32::NEG_INFINITY, f32::NAN, 2.0, 9.0],
            ..LaserScan::default()
        };
        let mut f = ScanFilter::new(Some("r/laser".into()), 4096);
        let got = f.accept(&s.to_cdr(), Instant::now()).unwrap();
        let r: Vec<f64> = got
            .ranges
            .iter()
            .map(|v| (v * 10.0).round() / 10.0)
            .collect();
        assert_eq!(r, vec![4.0, 0.1, 4.0, 2.0, 4.0]);
    }

    #[test]
    fn plausibility_follows_the_stamps() {
        let now = Instant::now();
        let a = StampedPose {
            x: 0.0,
            y: 0.0,
            yaw: 0.0,
            stamp_ns: 0,
            received: now,
        };
        let b = StampedPose {
            x: 0.3,
            stamp_ns: 1_000_000_000,
            ..a
        };
        assert!(plausible(&a, &b, 0.5));
        assert!(!plausible(&a, &b, 0.2));
        assert!(!plausible(&b, &a, 10.0));
    }
}
