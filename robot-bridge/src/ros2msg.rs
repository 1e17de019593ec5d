//! The `.msg` definitions of the messages in [`crate::msgs`], and their complete `ros2msg` form:
//! what an MCAP schema of encoding `ros2msg` holds so that a reader that knows no ROS types
//! (Foxglove, `mcap_ros2`, `rosbags`) can decode the CDR.
//!
//! Every definition is the field list of ROS 2 Jazzy's `.msg` file, in its order, comments
//! dropped: `builtin_interfaces` and `rcl_interfaces` from ros2/rcl_interfaces (branch `jazzy`),
//! the others from ros2/common_interfaces (branch `jazzy`). The complete form is built as
//! rosbag2 builds it (`docs/message_definition_encoding.md` of ros2/rosbag2): the top-level
//! definition first, then each type it uses, depth first, each behind a line of 80 `=` and a line
//! `MSG: pkg/Type`.

use std::collections::BTreeSet;

/// The line that separates the definitions of a complete `ros2msg` definition.
pub const DELIMITER: &str =
    "================================================================================";

/// A message with a ROS 2 type name (`pkg/msg/Type`) and a definition here.
pub trait RosType {
    const TYPE_NAME: &'static str;

    /// The complete `ros2msg` definition of the type (see [`complete_definition`]).
    fn definition() -> Option<String> {
        complete_definition(Self::TYPE_NAME)
    }
}

/// Each known type (`pkg/Type`, without `/msg/`) and its definition.
const DEFINITIONS: &[(&str, &str)] = &[
    // ros2/rcl_interfaces, jazzy: builtin_interfaces/msg/Time.msg
    ("builtin_interfaces/Time", "int32 sec\nuint32 nanosec\n"),
    // ros2/rcl_interfaces, jazzy: builtin_interfaces/msg/Duration.msg
    ("builtin_interfaces/Duration", "int32 sec\nuint32 nanosec\n"),
    // ros2/rcl_interfaces, jazzy: rcl_interfaces/msg/Log.msg
    (
        "rcl_interfaces/Log",
        "uint8 DEBUG=10\nuint8 INFO=20\nuint8 WARN=30\nuint8 ERROR=40\nuint8 FATAL=50\n\
         builtin_interfaces/Time stamp\nuint8 level\nstring name\nstring msg\nstring file\n\
         string function\nuint32 line\n",
    ),
    // ros2/common_interfaces, jazzy: std_msgs/msg/{Header,ColorRGBA,String,UInt32}.msg
    (
        "std_msgs/Header",
        "builtin_interfaces/Time stamp\nstring frame_id\n",
    ),
    (
        "std_msgs/ColorRGBA",
        "float32 r\nfloat32 g\nfloat32 b\nfloat32 a\n",
    ),
    ("std_msgs/String", "string data\n"),
    ("std_msgs/UInt32", "uint32 data\n"),
    // ros2/common_interfaces, jazzy: geometry_msgs/msg/*.msg
    ("geometry_msgs/Point", "float64 x\nfloat64 y\nfloat64 z\n"),
    ("geometry_msgs/Vector3", "float64 x\nfloat64 y\nfloat64 z\n"),
    (
        "geometry_msgs/Quaternion",
        "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
    ),
    (
        "geometry_msgs/Pose",
        "Point position\nQuaternion orientation\n",
    ),
    (
        "geometry_msgs/PoseStamped",
        "std_msgs/Header header\nPose pose\n",
    ),
    ("geometry_msgs/Twist", "Vector3 linear\nVector3 angular\n"),
    (
        "geometry_msgs/PoseWithCovariance",
        "Pose pose\nfloat64[36] covariance\n",
    ),
    (
        "geometry_msgs/TwistWithCovariance",
        "Twist twist\nfloat64[36] covariance\n",
    ),
    // ros2/common_interfaces, jazzy: nav_msgs/msg/Odometry.msg
    (
        "nav_msgs/Odometry",
        "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\n\
         geometry_msgs/TwistWithCovariance twist\n",
    ),
    // ros2/common_interfaces, jazzy: sensor_msgs/msg/{CompressedImage,LaserScan}.msg
    (
        "sensor_msgs/CompressedImage",
        "std_msgs/Header header\nstring format\nuint8[] data\n",
    ),
    (
        "sensor_msgs/LaserScan",
        "std_msgs/Header header\nfloat32 angle_min\nfloat32 angle_max\nfloat32 angle_increment\n\
         float32 time_increment\nfloat32 scan_time\nfloat32 range_min\nfloat32 range_max\n\
         float32[] ranges\nfloat32[] intensities\n",
    ),
    // ros2/common_interfaces, jazzy: visualization_msgs/msg/*.msg
    ("visualization_msgs/UVCoordinate", "float32 u\nfloat32 v\n"),
    (
        "visualization_msgs/MeshFile",
        "string filename\nuint8[] data\n",
    ),
    (
        "visualization_msgs/Marker",
        "int32 ARROW=0\nint32 CUBE=1\nint32 SPHERE=2\nint32 CYLINDER=3\nint32 LINE_STRIP=4\n\
         int32 LINE_LIST=5\nint32 CUBE_LIST=6\nint32 SPHERE_LIST=7\nint32 POINTS=8\n\
         int32 TEXT_VIEW_FACING=9\nint32 MESH_RESOURCE=10\nint32 TRIANGLE_LIST=11\n\
         int32 ARROW_STRIP=12\nint32 ADD=0\nint32 MODIFY=0\nint32 DELETE=2\nint32 DELETEALL=3\n\
         std_msgs/Header header\nstring ns\nint32 id\nint32 type\nint32 action\n\
         geometry_msgs/Pose pose\ngeometry_msgs/Vector3 scale\nstd_msgs/ColorRGBA color\n\
         builtin_interfaces/Duration lifetime\nbool frame_locked\ngeometry_msgs/Point[] points\n\
         std_msgs/ColorRGBA[] colors\nstring texture_resource\n\
         sensor_msgs/CompressedImage texture\nUVCoordinate[] uv_coordinates\nstring text\n\
         string mesh_resource\nMeshFile mesh_file\nbool mesh_use_embedded_materials\n",
    ),
    ("visualization_msgs/MarkerArray", "Marker[] markers\n"),
];

const PRIMITIVES: &[&str] = &[
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
    "uint32", "int64", "uint64", "string", "wstring",
];

/// `pkg/msg/Type` or `pkg/Type` as `pkg/Type`.
fn short_name(name: &str) -> String {
    match name.split('/').collect::<Vec<_>>().as_slice() {
        [pkg, "msg", ty] => format!("{pkg}/{ty}"),
        _ => name.to_string(),
    }
}

fn text_of(name: &str) -> Option<&'static str> {
    DEFINITIONS
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, text)| *text)
}

/// The types a definition's fields use (`pkg/Type`, sorted), a name without a package taken from
/// `package`.
fn dependencies(text: &str, package: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    for line in text.lines() {
        let Some(ty) = line.split_whitespace().next() else {
            continue;
        };
        if ty.starts_with('#') {
            continue;
        }
        // `Point[] points`, `float64[36] c`, `string<=8 s`: the base type.
        let base = ty.split(['[', '<']).next().unwrap_or(ty);
        if PRIMITIVES.contains(&base) {
            continue;
        }
        out.insert(if base.contains('/') {
            short_name(base)
        } else {
            format!("{package}/{base}")
        });
    }
    out
}

/// The complete `ros2msg` definition of `type_name` (`pkg/msg/Type` or `pkg/Type`), or `None` if
/// it, or a type it uses, has no definition here.
pub fn complete_definition(type_name: &str) -> Option<String> {
    fn append(name: &str, seen: &mut BTreeSet<String>, out: &mut String) -> Option<()> {
        let text = text_of(name)?;
        out.push_str(text);
        let package = name.split('/').next().unwrap_or_default();
        for dep in dependencies(text, package) {
            if seen.insert(dep.clone()) {
                out.push('\n');
                out.push_str(DELIMITER);
                out.push_str("\nMSG: ");
                out.push_str(&dep);
                out.push('\n');
                append(&dep, seen, out)?;
            }
        }
        Some(())
    }
    let top = short_name(type_name);
    let mut out = String::new();
    let mut seen = BTreeSet::from([top.clone()]);
    append(&top, &mut seen, &mut out)?;
    Some(out)
}

macro_rules! ros_types {
    ($($ty:ident => $name:literal),* $(,)?) => {
        $(impl RosType for crate::msgs::$ty {
            const TYPE_NAME: &'static str = $name;
        })*
        #[cfg(test)]
        const ALL: &[&str] = &[$($name),*];
    };
}

ros_types! {
    Time => "builtin_interfaces/msg/Time",
    DurationMsg => "builtin_interfaces/msg/Duration",
    Log => "rcl_interfaces/msg/Log",
    Header => "std_msgs/msg/Header",
    ColorRgba => "std_msgs/msg/ColorRGBA",
    StringMsg => "std_msgs/msg/String",
    UInt32 => "std_msgs/msg/UInt32",
    Vector3 => "geometry_msgs/msg/Vector3",
    Quaternion => "geometry_msgs/msg/Quaternion",
    Pose => "geometry_msgs/msg/Pose",
    PoseStamped => "geometry_msgs/msg/PoseStamped",
    Twist => "geometry_msgs/msg/Twist",
    PoseWithCovariance => "geometry_msgs/msg/PoseWithCovariance",
    TwistWithCovariance => "geometry_msgs/msg/TwistWithCovariance",
    Odometry => "nav_msgs/msg/Odometry",
    CompressedImage => "sensor_msgs/msg/CompressedImage",
    LaserScan => "sensor_msgs/msg/LaserScan",
    UvCoordinate => "visualization_msgs/msg/UVCoordinate",
    MeshFile => "visualization_msgs/msg/MeshFile",
    Marker => "visualization_msgs/msg/Marker",
    MarkerArray => "visualization_msgs/msg/MarkerArray",
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::PoseStamped;

    #[test]
    fn every_type_has_a_complete_definition() {
        for name in ALL {
            let def = complete_definition(name).unwrap_or_else(|| panic!("{name}"));
            // Every type used is defined once, behind its delimiter.
            let package = short_name(name);
            let package = package.split('/').next().unwrap();
            for dep in dependencies(text_of(&short_name(name)).unwrap(), package) {
                assert_eq!(
                    def.matches(&format!("{DELIMITER}\nMSG: {dep}\n")).count(),
                    1,
                    "{name}: {dep}"
                );
            }
        }
        assert!(complete_definition("std_msgs/msg/Nothing").is_none());
    }

    #[test]
    fn pose_stamped_is_laid_out_as_rosbag2_lays_it_out() {
        let want = format!(
            "std_msgs/Header header\nPose pose\n\
             \n{DELIMITER}\nMSG: geometry_msgs/Pose\nPoint position\nQuaternion orientation\n\
             \n{DELIMITER}\nMSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n\
             \n{DELIMITER}\nMSG: geometry_msgs/Quaternion\n\
             float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n\
             \n{DELIMITER}\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n\
             \n{DELIMITER}\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
        );
        assert_eq!(PoseStamped::definition().unwrap(), want);
        assert_eq!(DELIMITER.len(), 80);
    }
}
