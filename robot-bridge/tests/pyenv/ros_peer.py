"""A stand-in ROS 2 robot that nobody in this project wrote the stack of: the Python Zenoh
bindings (eclipse-zenoh from PyPI, another 1.x version than the bridge's) and rosbags' CDR. It
speaks rmw_zenoh's naming as rmw_zenoh_cpp's liveliness_utils.cpp forms it, Humble-style
(`TypeHashNotSupported` in every key and token) or Jazzy-style (`RIHS01_` hashes), for
robot-bridge/tests/independent.rs.

It publishes nav_msgs/Odometry on <ns>/odom at 50 Hz (x, y, yaw fixed by the flags), subscribes
to <ns>/cmd_vel on its distribution's exact key, as rmw_zenoh does, and ends after --commands
Twists or --seconds; then prints a JSON report on stdout.
"""
import argparse
import importlib.metadata
import json
import math
import struct
import threading
import time

import numpy as np
import zenoh
from rosbags.typesys import Stores, get_typestore

HASHES = {
    "nav_msgs/msg/Odometry": "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
    "geometry_msgs/msg/Twist": "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
}


def dds(kind):
    pkg, sub, name = kind.split("/")
    return f"{pkg}::{sub}::dds_::{name}_"


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--connect", required=True)
    p.add_argument("--namespace", default="/robot3")
    p.add_argument("--node", default="stand_in")
    p.add_argument("--distro", choices=["humble", "jazzy"], default="humble")
    p.add_argument("--no-tokens", action="store_true", help="declare no liveliness token")
    p.add_argument("--x", type=float, default=0.5)
    p.add_argument("--y", type=float, default=-3.0)
    p.add_argument("--yaw", type=float, default=0.25)
    p.add_argument("--commands", type=int, default=10)
    p.add_argument("--seconds", type=float, default=20.0)
    a = p.parse_args()

    store = get_typestore(Stores.ROS2_HUMBLE if a.distro == "humble" else Stores.ROS2_JAZZY)
    T = store.types
    ns = a.namespace.strip("/")
    hash_of = (lambda kind: "TypeHashNotSupported") if a.distro == "humble" else HASHES.get

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([a.connect]))
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    zid = str(session.zid())

    def key(topic, kind):
        return f"0/{ns}/{topic}/{dds(kind)}/{hash_of(kind)}"

    def token(entity, what, topic, kind):
        # liveliness_utils.cpp: admin space, domain, zid, node id, entity id, kind, enclave,
        # namespace, node, topic, type, hash, qos; '/' in a name written '%'.
        mangled_ns = "/" + ns if ns else "/"
        parts = ["@ros2_lv", "0", zid, "0", str(entity), what, "%",
                 mangled_ns.replace("/", "%"), a.node]
        if topic is not None:
            parts += [("/" + ns + "/" + topic).replace("/", "%"), dds(kind), hash_of(kind),
                      "::,10:,:,:,,"]
        return "/".join(parts)

    tokens = []
    if not a.no_tokens:
        tokens.append(session.liveliness().declare_token(token(0, "NN", None, None)))
        tokens.append(session.liveliness().declare_token(
            token(1, "MP", "odom", "nav_msgs/msg/Odometry")))
        tokens.append(session.liveliness().declare_token(
            token(2, "MS", "cmd_vel", "geometry_msgs/msg/Twist")))

    got = []
    done = threading.Event()

    def on_twist(sample):
        twist = store.deserialize_cdr(sample.payload.to_bytes(), "geometry_msgs/msg/Twist")
        att = sample.attachment.to_bytes() if sample.attachment is not None else b""
        seq = gid_len = None
        if len(att) == 33:
            seq, _stamp, gid_len = struct.unpack_from("<qqB", att)
        got.append({
            "key": str(sample.key_expr),
            "linear_x": twist.linear.x,
            "angular_z": twist.angular.z,
            "others": [twist.linear.y, twist.linear.z, twist.angular.x, twist.angular.y],
            "attachment_len": len(att),
            "sequence": seq,
            "gid_len": gid_len,
        })
        if len(got) >= a.commands:
            done.set()

    sub = session.declare_subscriber(key("cmd_vel", "geometry_msgs/msg/Twist"), on_twist)
    pub = session.declare_publisher(key("odom", "nav_msgs/msg/Odometry"))
    gid = bytes(range(1, 17))
    frame = (ns + "/") if ns else ""
    start = time.time()
    seq = 0
    while not done.is_set() and time.time() - start < a.seconds:
        seq += 1
        now = time.time_ns()
        odom = T["nav_msgs/msg/Odometry"](
            header=T["std_msgs/msg/Header"](
                stamp=T["builtin_interfaces/msg/Time"](sec=now // 10**9, nanosec=now % 10**9),
                frame_id=frame + "odom"),
            child_frame_id=frame + "base_link",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](
                pose=T["geometry_msgs/msg/Pose"](
                    position=T["geometry_msgs/msg/Point"](x=a.x, y=a.y, z=0.0),
                    orientation=T["geometry_msgs/msg/Quaternion"](
                        x=0.0, y=0.0, z=math.sin(a.yaw / 2), w=math.cos(a.yaw / 2))),
                covariance=np.zeros(36, dtype=np.float64)),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=T["geometry_msgs/msg/Twist"](
                    linear=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                    angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)),
                covariance=np.zeros(36, dtype=np.float64)),
        )
        payload = bytes(store.serialize_cdr(odom, "nav_msgs/msg/Odometry"))
        pub.put(payload, attachment=struct.pack("<qqB", seq, now, 16) + gid)
        done.wait(0.02)
    report = {
        "zenoh": importlib.metadata.version("eclipse-zenoh"),
        "rosbags": importlib.metadata.version("rosbags"),
        "zid": zid,
        "odometry_published": seq,
        "commands": got,
    }
    sub.undeclare()
    pub.undeclare()
    for t in tokens:
        t.undeclare()
    session.close()
    print(json.dumps(report), flush=True)


main()
