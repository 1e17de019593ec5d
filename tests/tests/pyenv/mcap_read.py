"""Reads an MCAP file written by `cogswarm export --mcap` with code nobody in this project wrote,
and prints what it holds as JSON on stdout (tests/tests/export.rs compares it with the run).

Every message is decoded twice, from the schema stored in the file alone: by mcap_ros2 (the MCAP
project's ROS 2 decoder) and by rosbags (its own CDR and .msg parser); the script fails if the
two disagree on any field it reports, or if a message cannot be decoded.

Usage: python mcap_read.py FILE.mcap
"""

import json
import sys

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.typesys import Stores, get_types_from_msg, get_typestore


def stamp(s):
    return {"sec": s.sec, "nanosec": s.nanosec}


def pose(m):
    p, q = m.pose.position, m.pose.orientation
    return {
        "frame_id": m.header.frame_id,
        "stamp": stamp(m.header.stamp),
        "x": p.x, "y": p.y, "z": p.z,
        "qx": q.x, "qy": q.y, "qz": q.z, "qw": q.w,
    }


def marker(m):
    return {
        "frame_id": m.header.frame_id,
        "ns": m.ns,
        "id": m.id,
        "type": m.type,
        "action": m.action,
        "x": m.pose.position.x,
        "y": m.pose.position.y,
        "scale": [m.scale.x, m.scale.y, m.scale.z],
        "color": [m.color.r, m.color.g, m.color.b, m.color.a],
        "points": [[p.x, p.y, p.z] for p in m.points],
        "colors": len(m.colors),
        "text": m.text,
    }


def fields(schema_name, m):
    if schema_name == "geometry_msgs/msg/PoseStamped":
        return pose(m)
    if schema_name == "std_msgs/msg/String":
        return {"data": m.data}
    if schema_name == "std_msgs/msg/UInt32":
        return {"data": int(m.data)}
    if schema_name == "rcl_interfaces/msg/Log":
        return {
            "stamp": stamp(m.stamp),
            "level": int(m.level),
            "name": m.name,
            "msg": m.msg,
        }
    if schema_name == "visualization_msgs/msg/MarkerArray":
        return {"markers": [marker(x) for x in m.markers]}
    raise SystemExit(f"unexpected schema {schema_name}")


def main(path):
    store = get_typestore(Stores.EMPTY)
    registered = set()
    out = {"channels": {}, "messages": [], "rosbags_agreed": 0}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        out["profile"] = header.profile
        out["library"] = header.library
        out["metadata"] = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            if schema.name not in registered:
                store.register(get_types_from_msg(schema.data.decode(), schema.name))
                registered.add(schema.name)
            out["channels"][channel.topic] = {
                "schema": schema.name,
                "schema_encoding": schema.encoding,
                "message_encoding": channel.message_encoding,
            }
            ours = fields(schema.name, decoded)
            theirs = fields(schema.name, store.deserialize_cdr(message.data, schema.name))
            if ours != theirs:
                raise SystemExit(f"{channel.topic} at {message.log_time}: mcap_ros2 {ours} != rosbags {theirs}")
            out["rosbags_agreed"] += 1
            out["messages"].append({
                "topic": channel.topic,
                "log_time": message.log_time,
                "publish_time": message.publish_time,
                "fields": ours,
            })
    json.dump(out, sys.stdout)


if __name__ == "__main__":
    main(sys.argv[1])
