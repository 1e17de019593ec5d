"""Serialises and reads the bridge's four message types with rosbags (an independent ROS 2 CDR
implementation, from PyPI), for robot-bridge/tests/independent.rs.

stdin: a JSON list of cases {"type": "geometry_msgs/msg/Twist", "fields": {...}, "hex": "..."},
"hex" being the bridge's own CDR of the same message. stdout: a JSON list of
{"hex": rosbags' CDR of "fields", "read": the fields rosbags reads from the bridge's "hex"}.
"""
import json
import sys

import numpy as np
from rosbags.typesys import Stores, get_typestore

STORE = get_typestore(Stores.ROS2_JAZZY)
T = STORE.types


def time(d):
    return T["builtin_interfaces/msg/Time"](sec=d["sec"], nanosec=d["nanosec"])


def header(d):
    return T["std_msgs/msg/Header"](stamp=time(d["stamp"]), frame_id=d["frame_id"])


def vector3(d, kind="geometry_msgs/msg/Vector3"):
    return T[kind](x=d["x"], y=d["y"], z=d["z"])


def quaternion(d):
    return T["geometry_msgs/msg/Quaternion"](x=d["x"], y=d["y"], z=d["z"], w=d["w"])


def pose(d):
    return T["geometry_msgs/msg/Pose"](
        position=vector3(d["position"], "geometry_msgs/msg/Point"),
        orientation=quaternion(d["orientation"]),
    )


def twist(d):
    return T["geometry_msgs/msg/Twist"](linear=vector3(d["linear"]), angular=vector3(d["angular"]))


def build(kind, d):
    if kind == "geometry_msgs/msg/Twist":
        return twist(d)
    if kind == "geometry_msgs/msg/PoseStamped":
        return T[kind](header=header(d["header"]), pose=pose(d["pose"]))
    if kind == "nav_msgs/msg/Odometry":
        return T[kind](
            header=header(d["header"]),
            child_frame_id=d["child_frame_id"],
            pose=T["geometry_msgs/msg/PoseWithCovariance"](
                pose=pose(d["pose"]["pose"]),
                covariance=np.array(d["pose"]["covariance"], dtype=np.float64),
            ),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=twist(d["twist"]["twist"]),
                covariance=np.array(d["twist"]["covariance"], dtype=np.float64),
            ),
        )
    if kind == "sensor_msgs/msg/LaserScan":
        return T[kind](
            header=header(d["header"]),
            angle_min=d["angle_min"],
            angle_max=d["angle_max"],
            angle_increment=d["angle_increment"],
            time_increment=d["time_increment"],
            scan_time=d["scan_time"],
            range_min=d["range_min"],
            range_max=d["range_max"],
            ranges=np.array(d["ranges"], dtype=np.float32),
            intensities=np.array(d["intensities"], dtype=np.float32),
        )
    raise SystemExit(f"cdr.py: unknown type {kind}")


def plain(value):
    """A rosbags message as plain JSON values (field names as in the .msg files)."""
    if isinstance(value, np.ndarray):
        return [float(v) for v in value]
    if hasattr(value, "__dataclass_fields__"):
        return {
            name: plain(getattr(value, name))
            for name in value.__dataclass_fields__
            if name != "__msgtype__"
        }
    if isinstance(value, (np.floating, float)):
        return float(value)
    if isinstance(value, (np.integer, int)):
        return int(value)
    return value


def main():
    out = []
    for case in json.load(sys.stdin):
        kind = case["type"]
        ours = STORE.serialize_cdr(build(kind, case["fields"]), kind)
        theirs = STORE.deserialize_cdr(bytes.fromhex(case["hex"]), kind)
        out.append({"hex": bytes(ours).hex(), "read": plain(theirs)})
    json.dump(out, sys.stdout)


main()
