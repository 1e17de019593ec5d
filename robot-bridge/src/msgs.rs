//! The ROS 2 messages the bridge exchanges, and their CDR wire form as rmw_zenoh carries it:
//! plain CDR (XCDR1), little endian, behind the 4-byte encapsulation header `00 01 00 00`.
//!
//! Alignment follows the CDR rules: a primitive of size n (1, 2, 4, 8) starts at an offset that is
//! a multiple of n, counted from the first byte after the encapsulation header. A string is a
//! `u32` length that counts its terminating NUL, its bytes, then the NUL; a sequence is a `u32`
//! element count, then the elements.
//!
//! Decoding is total: any byte string gives either a message whose every float is finite (the
//! ranges of a [`LaserScan`] aside, where ROS gives `inf` and `NaN` a meaning, REP 117) or a
//! [`CdrError`] naming what is wrong and where. It never panics and never allocates more than the
//! input can hold.

use thiserror::Error;

/// The encapsulation header of little-endian plain CDR.
pub const CDR_LE_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Longest string field the decoder accepts (frame ids are short; this bounds a hostile length).
pub const MAX_STRING_BYTES: usize = 256;

/// What is wrong with a CDR payload.
#[derive(Clone, Debug, PartialEq, Error)]
pub enum CdrError {
    #[error("payload of {len} bytes is shorter than the 4-byte encapsulation header")]
    NoHeader { len: usize },
    #[error("encapsulation {found:02x?} is not little-endian plain CDR (00 01)")]
    UnsupportedEncapsulation { found: [u8; 2] },
    #[error("truncated: {field} needs {need} bytes at offset {at}, only {have} left")]
    Truncated {
        field: &'static str,
        at: usize,
        need: usize,
        have: usize,
    },
    #[error("string {field} at offset {at} has length {len} (0, or over {MAX_STRING_BYTES})")]
    BadStringLength {
        field: &'static str,
        at: usize,
        len: u32,
    },
    #[error("string {field} at offset {at} is not NUL-terminated")]
    StringNotTerminated { field: &'static str, at: usize },
    #[error("string {field} at offset {at} is not UTF-8")]
    StringNotUtf8 { field: &'static str, at: usize },
    #[error("{field} is not finite ({value})")]
    NonFinite { field: &'static str, value: f64 },
    #[error("{field} is invalid: {why}")]
    Invalid {
        field: &'static str,
        why: &'static str,
    },
    #[error("{extra} bytes follow the message (at most 7 bytes of padding are allowed)")]
    TrailingBytes { extra: usize },
}

/// `builtin_interfaces/msg/Time`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// Nanoseconds since the epoch of the stamp; `None` for a negative time or nanosec >= 1e9.
    pub fn as_nanos(self) -> Option<u64> {
        if self.sec < 0 || self.nanosec >= 1_000_000_000 {
            return None;
        }
        Some(self.sec as u64 * 1_000_000_000 + u64::from(self.nanosec))
    }

    /// The stamp of `nanos` since the epoch (saturating at `i32::MAX` seconds).
    pub fn from_nanos(nanos: u64) -> Time {
        let sec = (nanos / 1_000_000_000).min(i32::MAX as u64) as i32;
        Time {
            sec,
            nanosec: (nanos % 1_000_000_000) as u32,
        }
    }
}

/// `std_msgs/msg/Header`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

/// `geometry_msgs/msg/Vector3` (also used for `Point`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `geometry_msgs/msg/Quaternion`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Quaternion::from_yaw(0.0)
    }
}

impl Quaternion {
    /// The rotation by `yaw` about z.
    pub fn from_yaw(yaw: f64) -> Quaternion {
        let (s, c) = (yaw / 2.0).sin_cos();
        Quaternion {
            x: 0.0,
            y: 0.0,
            z: s,
            w: c,
        }
    }
}

/// The heading about z (rad, in (-pi, pi]) of a quaternion, the one place the bridge reads it.
///
/// The formula `atan2(2(wz + xy), w^2 + x^2 - y^2 - z^2)` does not need a unit quaternion; a zero
/// or non-finite one is an error.
pub fn yaw_from_quaternion(q: &Quaternion) -> Result<f64, CdrError> {
    let norm2 = q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w;
    if !norm2.is_finite() {
        return Err(CdrError::NonFinite {
            field: "pose.orientation",
            value: norm2,
        });
    }
    if norm2 < 1e-12 {
        return Err(CdrError::Invalid {
            field: "pose.orientation",
            why: "zero quaternion",
        });
    }
    let siny = 2.0 * (q.w * q.z + q.x * q.y);
    let cosy = q.w * q.w + q.x * q.x - q.y * q.y - q.z * q.z;
    Ok(siny.atan2(cosy))
}

/// `geometry_msgs/msg/Pose`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Pose {
    pub position: Vector3,
    pub orientation: Quaternion,
}

/// `geometry_msgs/msg/Twist`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Twist {
    pub linear: Vector3,
    pub angular: Vector3,
}

/// `geometry_msgs/msg/PoseWithCovariance`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseWithCovariance {
    pub pose: Pose,
    pub covariance: [f64; 36],
}

/// `geometry_msgs/msg/TwistWithCovariance`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TwistWithCovariance {
    pub twist: Twist,
    pub covariance: [f64; 36],
}

/// `nav_msgs/msg/Odometry`.
#[derive(Clone, Debug, PartialEq)]
pub struct Odometry {
    pub header: Header,
    pub child_frame_id: String,
    pub pose: PoseWithCovariance,
    pub twist: TwistWithCovariance,
}

/// `geometry_msgs/msg/PoseStamped`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PoseStamped {
    pub header: Header,
    pub pose: Pose,
}

/// `sensor_msgs/msg/LaserScan`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LaserScan {
    pub header: Header,
    pub angle_min: f32,
    pub angle_max: f32,
    pub angle_increment: f32,
    pub time_increment: f32,
    pub scan_time: f32,
    pub range_min: f32,
    pub range_max: f32,
    pub ranges: Vec<f32>,
    pub intensities: Vec<f32>,
}

/// A message with a CDR form.
pub trait CdrMessage: Sized {
    /// Writes the body (no encapsulation header).
    fn write(&self, w: &mut CdrWriter);
    /// Reads the body, checking every value.
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError>;

    /// The full payload: encapsulation header, then the body.
    fn to_cdr(&self) -> Vec<u8> {
        let mut w = CdrWriter::new();
        self.write(&mut w);
        w.finish()
    }

    /// Decodes a full payload (header included).
    fn from_cdr(bytes: &[u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(bytes)?;
        let msg = Self::read(&mut r)?;
        r.finish()?;
        Ok(msg)
    }
}

/// Serialises CDR, aligning each primitive to its size.
pub struct CdrWriter {
    buf: Vec<u8>,
}

impl Default for CdrWriter {
    fn default() -> Self {
        Self::new()
    }
}

impl CdrWriter {
    pub fn new() -> CdrWriter {
        let mut buf = Vec::with_capacity(128);
        buf.extend_from_slice(&CDR_LE_HEADER);
        CdrWriter { buf }
    }

    fn align(&mut self, n: usize) {
        while !(self.buf.len() - 4).is_multiple_of(n) {
            self.buf.push(0);
        }
    }

    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub fn f32(&mut self, v: f32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }

    pub fn f32_seq(&mut self, v: &[f32]) {
        self.u32(v.len() as u32);
        for &x in v {
            self.f32(x);
        }
    }

    /// The payload written so far.
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}

/// Reads CDR from a payload, bounds- and alignment-checked.
pub struct CdrReader<'a> {
    body: &'a [u8],
    pos: usize,
}

impl<'a> CdrReader<'a> {
    /// Checks the encapsulation header and positions after it.
    pub fn new(bytes: &'a [u8]) -> Result<CdrReader<'a>, CdrError> {
        if bytes.len() < 4 {
            return Err(CdrError::NoHeader { len: bytes.len() });
        }
        if bytes[0..2] != CDR_LE_HEADER[0..2] {
            return Err(CdrError::UnsupportedEncapsulation {
                found: [bytes[0], bytes[1]],
            });
        }
        Ok(CdrReader {
            body: &bytes[4..],
            pos: 0,
        })
    }

    fn take(&mut self, field: &'static str, align: usize, n: usize) -> Result<&'a [u8], CdrError> {
        let start = self.pos.div_ceil(align) * align;
        let have = self.body.len().saturating_sub(start);
        if have < n {
            return Err(CdrError::Truncated {
                field,
                at: start + 4,
                need: n,
                have,
            });
        }
        self.pos = start + n;
        Ok(&self.body[start..start + n])
    }

    pub fn u32(&mut self, field: &'static str) -> Result<u32, CdrError> {
        let b = self.take(field, 4, 4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    pub fn i32(&mut self, field: &'static str) -> Result<i32, CdrError> {
        let b = self.take(field, 4, 4)?;
        Ok(i32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    /// An `f32` that may be non-finite.
    pub fn f32_raw(&mut self, field: &'static str) -> Result<f32, CdrError> {
        let b = self.take(field, 4, 4)?;
        Ok(f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    /// A finite `f32`.
    pub fn f32(&mut self, field: &'static str) -> Result<f32, CdrError> {
        let v = self.f32_raw(field)?;
        finite(field, f64::from(v))?;
        Ok(v)
    }

    /// A finite `f64`.
    pub fn f64(&mut self, field: &'static str) -> Result<f64, CdrError> {
        let b = self.take(field, 8, 8)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        let v = f64::from_le_bytes(a);
        finite(field, v)?;
        Ok(v)
    }

    pub fn string(&mut self, field: &'static str) -> Result<String, CdrError> {
        let len = self.u32(field)?;
        let at = self.pos + 4;
        if len == 0 || len as usize > MAX_STRING_BYTES + 1 {
            return Err(CdrError::BadStringLength { field, at, len });
        }
        let b = self.take(field, 1, len as usize)?;
        let (text, nul) = b.split_at(b.len() - 1);
        if nul != [0] {
            return Err(CdrError::StringNotTerminated { field, at });
        }
        let s = std::str::from_utf8(text).map_err(|_| CdrError::StringNotUtf8 { field, at })?;
        Ok(s.to_owned())
    }

    /// A sequence of `f32` that may hold non-finite values; its length is checked against what
    /// is left before anything is allocated.
    pub fn f32_seq_raw(&mut self, field: &'static str) -> Result<Vec<f32>, CdrError> {
        let n = self.u32(field)? as usize;
        let bytes = self.take(field, 4, n.saturating_mul(4))?;
        Ok(bytes
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect())
    }

    /// Everything was read, but for at most 7 bytes of padding.
    pub fn finish(self) -> Result<(), CdrError> {
        let extra = self.body.len() - self.pos;
        if extra > 7 {
            return Err(CdrError::TrailingBytes { extra });
        }
        Ok(())
    }
}

fn finite(field: &'static str, value: f64) -> Result<(), CdrError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(CdrError::NonFinite { field, value })
    }
}

impl CdrMessage for Time {
    fn write(&self, w: &mut CdrWriter) {
        w.i32(self.sec);
        w.u32(self.nanosec);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        let sec = r.i32("header.stamp.sec")?;
        let nanosec = r.u32("header.stamp.nanosec")?;
        let t = Time { sec, nanosec };
        if t.as_nanos().is_none() {
            return Err(CdrError::Invalid {
                field: "header.stamp",
                why: "negative seconds or nanosec >= 1e9",
            });
        }
        Ok(t)
    }
}

impl CdrMessage for Header {
    fn write(&self, w: &mut CdrWriter) {
        self.stamp.write(w);
        w.string(&self.frame_id);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Header {
            stamp: Time::read(r)?,
            frame_id: r.string("header.frame_id")?,
        })
    }
}

fn write_vector3(w: &mut CdrWriter, v: &Vector3) {
    w.f64(v.x);
    w.f64(v.y);
    w.f64(v.z);
}

fn read_vector3(r: &mut CdrReader<'_>, field: &'static str) -> Result<Vector3, CdrError> {
    Ok(Vector3 {
        x: r.f64(field)?,
        y: r.f64(field)?,
        z: r.f64(field)?,
    })
}

fn write_pose(w: &mut CdrWriter, p: &Pose) {
    write_vector3(w, &p.position);
    let q = &p.orientation;
    for v in [q.x, q.y, q.z, q.w] {
        w.f64(v);
    }
}

fn read_pose(r: &mut CdrReader<'_>) -> Result<Pose, CdrError> {
    let position = read_vector3(r, "pose.position")?;
    let f = "pose.orientation";
    let orientation = Quaternion {
        x: r.f64(f)?,
        y: r.f64(f)?,
        z: r.f64(f)?,
        w: r.f64(f)?,
    };
    yaw_from_quaternion(&orientation)?;
    Ok(Pose {
        position,
        orientation,
    })
}

fn write_covariance(w: &mut CdrWriter, c: &[f64; 36]) {
    for &v in c {
        w.f64(v);
    }
}

fn read_covariance(r: &mut CdrReader<'_>, field: &'static str) -> Result<[f64; 36], CdrError> {
    let mut c = [0.0; 36];
    for v in &mut c {
        *v = r.f64(field)?;
    }
    Ok(c)
}

impl CdrMessage for Twist {
    fn write(&self, w: &mut CdrWriter) {
        write_vector3(w, &self.linear);
        write_vector3(w, &self.angular);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Twist {
            linear: read_vector3(r, "twist.linear")?,
            angular: read_vector3(r, "twist.angular")?,
        })
    }
}

impl CdrMessage for Odometry {
    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        w.string(&self.child_frame_id);
        write_pose(w, &self.pose.pose);
        write_covariance(w, &self.pose.covariance);
        self.twist.twist.write(w);
        write_covariance(w, &self.twist.covariance);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        let header = Header::read(r)?;
        let child_frame_id = r.string("child_frame_id")?;
        let pose = PoseWithCovariance {
            pose: read_pose(r)?,
            covariance: read_covariance(r, "pose.covariance")?,
        };
        let twist = TwistWithCovariance {
            twist: Twist::read(r)?,
            covariance: read_covariance(r, "twist.covariance")?,
        };
        Ok(Odometry {
            header,
            child_frame_id,
            pose,
            twist,
        })
    }
}

impl CdrMessage for PoseStamped {
    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        write_pose(w, &self.pose);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(PoseStamped {
            header: Header::read(r)?,
            pose: read_pose(r)?,
        })
    }
}

impl CdrMessage for LaserScan {
    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        for v in [
            self.angle_min,
            self.angle_max,
            self.angle_increment,
            self.time_increment,
            self.scan_time,
            self.range_min,
            self.range_max,
        ] {
            w.f32(v);
        }
        w.f32_seq(&self.ranges);
        w.f32_seq(&self.intensities);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        let header = Header::read(r)?;
        let scan = LaserScan {
            header,
            angle_min: r.f32("angle_min")?,
            angle_max: r.f32("angle_max")?,
            angle_increment: r.f32("angle_increment")?,
            time_increment: r.f32("time_increment")?,
            scan_time: r.f32("scan_time")?,
            range_min: r.f32("range_min")?,
            range_max: r.f32("range_max")?,
            ranges: r.f32_seq_raw("ranges")?,
            intensities: r.f32_seq_raw("intensities")?,
        };
        if scan.range_max <= 0.0 || scan.range_min < 0.0 || scan.range_min > scan.range_max {
            return Err(CdrError::Invalid {
                field: "range_min/range_max",
                why: "need 0 <= range_min <= range_max, range_max > 0",
            });
        }
        if !scan.ranges.is_empty() && scan.angle_increment == 0.0 {
            return Err(CdrError::Invalid {
                field: "angle_increment",
                why: "zero with a non-empty scan",
            });
        }
        Ok(scan)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn odom() -> Odometry {
        Odometry {
            header: Header {
                stamp: Time {
                    sec: 12,
                    nanosec: 500,
                },
                frame_id: "r1/odom".into(),
            },
            child_frame_id: "r1/base_link".into(),
            pose: PoseWithCovariance {
                pose: Pose {
                    position: Vector3 {
                        x: 1.5,
                        y: -2.0,
                        z: 0.0,
                    },
                    orientation: Quaternion::from_yaw(0.75),
                },
                covariance: [0.01; 36],
            },
            twist: TwistWithCovariance {
                twist: Twist::default(),
                covariance: [0.0; 36],
            },
        }
    }

    #[test]
    fn odometry_round_trips_and_every_truncation_is_an_error() {
        let o = odom();
        let bytes = o.to_cdr();
        assert_eq!(Odometry::from_cdr(&bytes).unwrap(), o);
        for cut in 0..bytes.len() - 7 {
            assert!(Odometry::from_cdr(&bytes[..cut]).is_err(), "cut at {cut}");
        }
    }

    #[test]
    fn yaw_comes_back_from_the_quaternion() {
        for i in -31..=31 {
            let yaw = f64::from(i) * 0.1;
            let got = yaw_from_quaternion(&Quaternion::from_yaw(yaw)).unwrap();
            assert!((got - yaw).abs() < 1e-12, "{yaw} -> {got}");
        }
        let scaled = Quaternion {
            x: 0.0,
            y: 0.0,
            z: 2.0 * 0.5f64.sin(),
            w: 2.0 * 0.5f64.cos(),
        };
        assert!((yaw_from_quaternion(&scaled).unwrap() - 1.0).abs() < 1e-12);
        let zero = Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 0.0,
        };
        assert!(yaw_from_quaternion(&zero).is_err());
    }

    #[test]
    fn a_nan_pose_is_rejected_by_name() {
        let mut o = odom();
        o.pose.pose.position.x = f64::NAN;
        let err = Odometry::from_cdr(&o.to_cdr()).unwrap_err();
        assert!(
            matches!(
                err,
                CdrError::NonFinite {
                    field: "pose.position",
                    ..
                }
            ),
            "{err}"
        );
        let mut o = odom();
        o.twist.twist.angular.z = f64::INFINITY;
        assert!(matches!(
            Odometry::from_cdr(&o.to_cdr()),
            Err(CdrError::NonFinite { .. })
        ));
    }

    #[test]
    fn a_hostile_sequence_length_allocates_nothing() {
        let scan = LaserScan {
            header: Header::default(),
            angle_increment: 0.1,
            range_max: 5.0,
            ranges: vec![1.0; 3],
            ..LaserScan::default()
        };
        let mut bytes = scan.to_cdr();
        assert_eq!(LaserScan::from_cdr(&bytes).unwrap(), scan);
        // The ranges' count sits after the header (4 + 8 + 4 + 1 -> padded) and seven f32.
        let count_at = bytes.len() - 4 - 4 * 3 - 4;
        bytes[count_at..count_at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(matches!(
            LaserScan::from_cdr(&bytes),
            Err(CdrError::Truncated {
                field: "ranges",
                ..
            })
        ));
    }

    #[test]
    fn big_endian_and_short_payloads_are_refused() {
        assert_eq!(Twist::from_cdr(&[0, 1]), Err(CdrError::NoHeader { len: 2 }));
        let mut be = Twist::default().to_cdr();
        be[1] = 0;
        assert!(matches!(
            Twist::from_cdr(&be),
            Err(CdrError::UnsupportedEncapsulation { .. })
        ));
    }
}
