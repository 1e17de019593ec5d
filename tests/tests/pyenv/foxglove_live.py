"""A client of a live run's Foxglove WebSocket server (`cogswarm run --view --foxglove`), written
against the protocol's public specification (foxglove/ws-protocol) with the `websockets` package,
decoding every message with rosbags from the schema the server advertised: nothing of the
Foxglove SDK or of this project. Prints what it saw as JSON on stdout (tests/tests/live_view.rs).

Usage: python foxglove_live.py ws://127.0.0.1:PORT ROBOT POSES
  subscribes to /robot_ROBOT/pose, /arena and /rosout, and reads until POSES poses and the arena
  came (the server sends the arena again every 0.5 s), or 30 s passed.
"""

import asyncio
import json
import struct
import sys
import time

import websockets
from rosbags.typesys import Stores, get_types_from_msg, get_typestore


def typestore_for(name, schema):
    """A rosbags type store knowing `name` (and its dependencies) from a ros2msg schema text."""
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(schema, name))
    return store


async def connect(url):
    """The server comes up once the run's agents joined: try for up to 60 s."""
    until = time.monotonic() + 60
    while True:
        try:
            return await websockets.connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None)
        except OSError:
            if time.monotonic() > until:
                raise
            await asyncio.sleep(0.1)


async def main(url, robot, wanted):
    async with await connect(url) as ws:
        assert ws.subprotocol == "foxglove.sdk.v1", ws.subprotocol
        channels, subscribed, seen = {}, {}, {"server": None, "poses": [], "arena": 0, "walls": 0, "logs": []}
        topics = {f"/robot_{robot}/pose", "/arena", "/rosout"}
        next_id = 1
        until = time.monotonic() + 30
        while time.monotonic() < until and (len(seen["poses"]) < wanted or not seen["arena"]):
            try:
                message = await asyncio.wait_for(ws.recv(), timeout=until - time.monotonic())
            except asyncio.TimeoutError:
                break
            if isinstance(message, str):
                m = json.loads(message)
                if m["op"] == "serverInfo":
                    seen["server"] = m["name"]
                elif m["op"] == "advertise":
                    for c in m["channels"]:
                        channels[c["id"]] = c
                        if c["topic"] in topics and c["id"] not in subscribed.values():
                            assert c["encoding"] == "cdr", c
                            assert c["schemaEncoding"] == "ros2msg", c
                            store = typestore_for(c["schemaName"], c["schema"])
                            subscribed[next_id] = (c["id"], c["topic"], c["schemaName"], store)
                            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                                {"id": next_id, "channelId": c["id"]}]}))
                            next_id += 1
                continue
            opcode = message[0]
            if opcode != 1:  # messageData
                continue
            sub, log_time = struct.unpack_from("<IQ", message, 1)
            _, topic, type_name, store = subscribed[sub]
            msg = store.deserialize_cdr(bytes(message[13:]), type_name)
            if topic.endswith("/pose"):
                p = msg.pose.position
                seen["poses"].append({
                    "log_time": log_time,
                    "stamp_ns": msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec,
                    "frame_id": msg.header.frame_id, "x": p.x, "y": p.y})
            elif topic == "/arena":
                seen["arena"] += 1
                seen["walls"] = max(seen["walls"], sum(len(m.points) for m in msg.markers if m.type == 5))
            elif topic == "/rosout":
                seen["logs"].append(msg.msg)
        print(json.dumps(seen))


asyncio.run(main(sys.argv[1], int(sys.argv[2]), int(sys.argv[3])))
