//! The ROS 2 messages the bridge exchanges, and their CDR wire form as rmw_zenoh carries it:
//! plain CDR (XCDR1), little endian, behind the 4-byte encapsulation header `00 01 00 00`. The
//! same codec writes the messages of `cogswarm export --mcap` (the arena as a `MarkerArray`, the
//! run's events as `rcl_interfaces/msg/Log`, modes as `std_msgs/msg/String`, counts as
//! `std_msgs/msg/UInt32`): there is one CDR implementation in the project, this one. Their
//! `.msg` definitions are in [`crate::ros2msg`].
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

/// `builtin_interfaces/msg/Duration` (named so beside `std::time::Duration`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DurationMsg {
    pub sec: i32,
    pub nanosec: u32,
}

/// `std_msgs/msg/ColorRGBA` (each channel in [0, 1]).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ColorRgba {
    pub r: f32,
    pub g: f32,
    pub b: f32,
    pub a: f32,
}

/// `std_msgs/msg/String` (named so beside `std::string::String`).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct StringMsg {
    pub data: String,
}

/// `std_msgs/msg/UInt32`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct UInt32 {
    pub data: u32,
}

/// `sensor_msgs/msg/CompressedImage` (a [`Marker`]'s texture; empty in what cogswarm writes).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CompressedImage {
    pub header: Header,
    pub format: String,
    pub data: Vec<u8>,
}

/// `visualization_msgs/msg/UVCoordinate`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct UvCoordinate {
    pub u: f32,
    pub v: f32,
}

/// `visualization_msgs/msg/MeshFile`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MeshFile {
    pub filename: String,
    pub data: Vec<u8>,
}

/// `visualization_msgs/msg/Marker` (ROS 2 Jazzy's fields, in its order).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Marker {
    pub header: Header,
    pub ns: String,
    pub id: i32,
    /// The field `type`: one of the shape constants ([`Marker::LINE_LIST`], ...).
    pub kind: i32,
    pub action: i32,
    pub pose: Pose,
    pub scale: Vector3,
    pub color: ColorRgba,
    /// Zero: the marker stays until replaced or deleted.
    pub lifetime: DurationMsg,
    pub frame_locked: bool,
    pub points: Vec<Vector3>,
    pub colors: Vec<ColorRgba>,
    pub texture_resource: String,
    pub texture: CompressedImage,
    pub uv_coordinates: Vec<UvCoordinate>,
    pub text: String,
    pub mesh_resource: String,
    pub mesh_file: MeshFile,
    pub mesh_use_embedded_materials: bool,
}

impl Marker {
    pub const ARROW: i32 = 0;
    pub const CUBE: i32 = 1;
    pub const SPHERE: i32 = 2;
    pub const CYLINDER: i32 = 3;
    pub const LINE_STRIP: i32 = 4;
    pub const LINE_LIST: i32 = 5;
    pub const CUBE_LIST: i32 = 6;
    pub const SPHERE_LIST: i32 = 7;
    pub const POINTS: i32 = 8;
    pub const TEXT_VIEW_FACING: i32 = 9;
    pub const MESH_RESOURCE: i32 = 10;
    pub const TRIANGLE_LIST: i32 = 11;
    pub const ARROW_STRIP: i32 = 12;
    pub const ADD: i32 = 0;
    pub const MODIFY: i32 = 0;
    pub const DELETE: i32 = 2;
    pub const DELETEALL: i32 = 3;
}

/// `visualization_msgs/msg/MarkerArray`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MarkerArray {
    pub markers: Vec<Marker>,
}

/// `rcl_interfaces/msg/Log` (what `/rosout` carries).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Log {
    pub stamp: Time,
    /// One of [`Log::DEBUG`] .. [`Log::FATAL`].
    pub level: u8,
    pub name: String,
    pub msg: String,
    pub file: String,
    pub function: String,
    pub line: u32,
}

impl Log {
    pub const DEBUG: u8 = 10;
    pub const INFO: u8 = 20;
    pub const WARN: u8 = 30;
    pub const ERROR: u8 = 40;
    pub const FATAL: u8 = 50;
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

    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }

    /// A `bool`: one byte, 0 or 1.
    pub fn bool(&mut self, v: bool) {
        self.u8(u8::from(v));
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

    /// A sequence's element count (the elements follow, written by the caller).
    pub fn seq_len(&mut self, n: usize) {
        self.u32(n as u32);
    }

    pub fn u8_seq(&mut self, v: &[u8]) {
        self.u32(v.len() as u32);
        self.buf.extend_from_slice(v);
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

    pub fn u8(&mut self, field: &'static str) -> Result<u8, CdrError> {
        Ok(self.take(field, 1, 1)?[0])
    }

    /// A `bool`: a byte that must be 0 or 1.
    pub fn bool(&mut self, field: &'static str) -> Result<bool, CdrError> {
        match self.u8(field)? {
            0 => Ok(false),
            1 => Ok(true),
            _ => Err(CdrError::Invalid {
                field,
                why: "a bool byte other than 0 or 1",
            }),
        }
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

    /// A sequence's element count, checked against what is left (each element takes at least
    /// `min_element_bytes`) before the caller allocates anything for it.
    pub fn seq_len(
        &mut self,
        field: &'static str,
        min_element_bytes: usize,
    ) -> Result<usize, CdrError> {
        let n = self.u32(field)? as usize;
        let have = self.body.len() - self.pos;
        let need = n.saturating_mul(min_element_bytes.max(1));
        if need > have {
            return Err(CdrError::Truncated {
                field,
                at: self.pos + 4,
                need,
                have,
            });
        }
        Ok(n)
    }

    pub fn u8_seq(&mut self, field: &'static str) -> Result<Vec<u8>, CdrError> {
        let n = self.u32(field)? as usize;
        Ok(self.take(field, 1, n)?.to_vec())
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

impl CdrMessage for DurationMsg {
    fn write(&self, w: &mut CdrWriter) {
        w.i32(self.sec);
        w.u32(self.nanosec);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        let sec = r.i32("duration.sec")?;
        let nanosec = r.u32("duration.nanosec")?;
        if nanosec >= 1_000_000_000 {
            return Err(CdrError::Invalid {
                field: "duration.nanosec",
                why: "nanosec >= 1e9",
            });
        }
        Ok(DurationMsg { sec, nanosec })
    }
}

impl CdrMessage for ColorRgba {
    fn write(&self, w: &mut CdrWriter) {
        for v in [self.r, self.g, self.b, self.a] {
            w.f32(v);
        }
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        let f = "color";
        Ok(ColorRgba {
            r: r.f32(f)?,
            g: r.f32(f)?,
            b: r.f32(f)?,
            a: r.f32(f)?,
        })
    }
}

impl CdrMessage for StringMsg {
    fn write(&self, w: &mut CdrWriter) {
        w.string(&self.data);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(StringMsg {
            data: r.string("data")?,
        })
    }
}

impl CdrMessage for UInt32 {
    fn write(&self, w: &mut CdrWriter) {
        w.u32(self.data);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(UInt32 {
            data: r.u32("data")?,
        })
    }
}

impl CdrMessage for CompressedImage {
    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        w.string(&self.format);
        w.u8_seq(&self.data);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(CompressedImage {
            header: Header::read(r)?,
            format: r.string("texture.format")?,
            data: r.u8_seq("texture.data")?,
        })
    }
}

impl CdrMessage for MeshFile {
    fn write(&self, w: &mut CdrWriter) {
        w.string(&self.filename);
        w.u8_seq(&self.data);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(MeshFile {
            filename: r.string("mesh_file.filename")?,
            data: r.u8_seq("mesh_file.data")?,
        })
    }
}

impl CdrMessage for Marker {
    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        w.string(&self.ns);
        w.i32(self.id);
        w.i32(self.kind);
        w.i32(self.action);
        write_pose(w, &self.pose);
        write_vector3(w, &self.scale);
        self.color.write(w);
        self.lifetime.write(w);
        w.bool(self.frame_locked);
        w.seq_len(self.points.len());
        for p in &self.points {
            write_vector3(w, p);
        }
        w.seq_len(self.colors.len());
        for c in &self.colors {
            c.write(w);
        }
        w.string(&self.texture_resource);
        self.texture.write(w);
        w.seq_len(self.uv_coordinates.len());
        for uv in &self.uv_coordinates {
            w.f32(uv.u);
            w.f32(uv.v);
        }
        w.string(&self.text);
        w.string(&self.mesh_resource);
        self.mesh_file.write(w);
        w.bool(self.mesh_use_embedded_materials);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        let header = Header::read(r)?;
        let ns = r.string("ns")?;
        let id = r.i32("id")?;
        let kind = r.i32("type")?;
        let action = r.i32("action")?;
        let pose = read_pose(r)?;
        let scale = read_vector3(r, "scale")?;
        let color = ColorRgba::read(r)?;
        let lifetime = DurationMsg::read(r)?;
        let frame_locked = r.bool("frame_locked")?;
        let n = r.seq_len("points", 24)?;
        let mut points = Vec::with_capacity(n);
        for _ in 0..n {
            points.push(read_vector3(r, "points")?);
        }
        let n = r.seq_len("colors", 16)?;
        let mut colors = Vec::with_capacity(n);
        for _ in 0..n {
            colors.push(ColorRgba::read(r)?);
        }
        let texture_resource = r.string("texture_resource")?;
        let texture = CompressedImage::read(r)?;
        let n = r.seq_len("uv_coordinates", 8)?;
        let mut uv_coordinates = Vec::with_capacity(n);
        for _ in 0..n {
            uv_coordinates.push(UvCoordinate {
                u: r.f32("uv_coordinates")?,
                v: r.f32("uv_coordinates")?,
            });
        }
        Ok(Marker {
            header,
            ns,
            id,
            kind,
            action,
            pose,
            scale,
            color,
            lifetime,
            frame_locked,
            points,
            colors,
            texture_resource,
            texture,
            uv_coordinates,
            text: r.string("text")?,
            mesh_resource: r.string("mesh_resource")?,
            mesh_file: MeshFile::read(r)?,
            mesh_use_embedded_materials: r.bool("mesh_use_embedded_materials")?,
        })
    }
}

impl CdrMessage for MarkerArray {
    fn write(&self, w: &mut CdrWriter) {
        w.seq_len(self.markers.len());
        for m in &self.markers {
            m.write(w);
        }
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        // A marker takes well over 100 bytes; 100 bounds the count before allocating.
        let n = r.seq_len("markers", 100)?;
        let mut markers = Vec::with_capacity(n);
        for _ in 0..n {
            markers.push(Marker::read(r)?);
        }
        Ok(MarkerArray { markers })
    }
}

impl CdrMessage for Log {
    fn write(&self, w: &mut CdrWriter) {
        self.stamp.write(w);
        w.u8(self.level);
        w.string(&self.name);
        w.string(&self.msg);
        w.string(&self.file);
        w.string(&self.function);
        w.u32(self.line);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Log {
            stamp: Time::read(r)?,
            level: r.u8("level")?,
            name: r.string("name")?,
            msg: r.string("msg")?,
            file: r.string("file")?,
            function: r.string("function")?,
            line: r.u32("line")?,
        })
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

    fn marker_array() -> MarkerArray {
        let p = |x, y| Vector3 { x, y, z: 0.0 };
        MarkerArray {
            markers: vec![
                Marker {
                    header: Header {
                        stamp: Time::default(),
                        frame_id: "arena".into(),
                    },
                    ns: "walls".into(),
                    kind: Marker::LINE_LIST,
                    scale: p(0.05, 0.0),
                    color: ColorRgba {
                        r: 0.5,
                        g: 0.5,
                        b: 0.5,
                        a: 1.0,
                    },
                    points: vec![p(-1.0, -1.0), p(1.0, -1.0)],
                    ..Marker::default()
                },
                Marker {
                    ns: "goals".into(),
                    id: 7,
                    kind: Marker::CYLINDER,
                    frame_locked: true,
                    colors: vec![ColorRgba::default()],
                    uv_coordinates: vec![UvCoordinate { u: 0.25, v: 0.5 }],
                    text: "goal 1".into(),
                    mesh_file: MeshFile {
                        filename: "m".into(),
                        data: vec![1, 2, 3],
                    },
                    mesh_use_embedded_materials: true,
                    ..Marker::default()
                },
            ],
        }
    }

    #[test]
    fn markers_and_logs_round_trip_and_every_truncation_is_an_error() {
        let m = marker_array();
        let bytes = m.to_cdr();
        assert_eq!(MarkerArray::from_cdr(&bytes).unwrap(), m);
        for cut in 0..bytes.len() - 7 {
            assert!(
                MarkerArray::from_cdr(&bytes[..cut]).is_err(),
                "cut at {cut}"
            );
        }
        let log = Log {
            stamp: Time {
                sec: 3,
                nanosec: 100,
            },
            level: Log::WARN,
            name: "cogswarm".into(),
            msg: "robot 2 starved".into(),
            ..Log::default()
        };
        let bytes = log.to_cdr();
        assert_eq!(Log::from_cdr(&bytes).unwrap(), log);
        for cut in 0..bytes.len() - 7 {
            assert!(Log::from_cdr(&bytes[..cut]).is_err(), "cut at {cut}");
        }
        let s = StringMsg {
            data: "planning".into(),
        };
        assert_eq!(StringMsg::from_cdr(&s.to_cdr()).unwrap(), s);
        assert_eq!(
            UInt32::from_cdr(&UInt32 { data: 3 }.to_cdr()),
            Ok(UInt32 { data: 3 })
        );
    }

    #[test]
    fn a_hostile_marker_count_allocates_nothing_and_a_bad_bool_is_named() {
        let mut bytes = MarkerArray::default().to_cdr();
        bytes[4..8].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(matches!(
            MarkerArray::from_cdr(&bytes),
            Err(CdrError::Truncated {
                field: "markers",
                ..
            })
        ));
        let m = Marker::default();
        let mut bytes = m.to_cdr();
        // The last byte is mesh_use_embedded_materials.
        *bytes.last_mut().unwrap() = 2;
        assert!(matches!(
            Marker::from_cdr(&bytes),
            Err(CdrError::Invalid {
                field: "mesh_use_embedded_materials",
                ..
            })
        ));
    }
}
