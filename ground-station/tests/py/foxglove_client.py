#!/usr/bin/env python3
"""A Foxglove WebSocket client (foxglove.websocket.v1, with the `websockets` library):
connects, reads serverInfo and the advertisements, subscribes to one topic and decodes its
messages (JSON) for a while; every message on a `foxglove.*` schema is also parsed as
Foxglove's own published definition of it (foxglove_official.py). Prints one JSON object;
the Rust test asserts."""
import argparse
import asyncio
import json
import struct
import time

import websockets

import foxglove_official

ap = argparse.ArgumentParser()
ap.add_argument("--url", required=True)
ap.add_argument("--topic", required=True)
ap.add_argument("--seconds", type=float, default=3.0)
a = ap.parse_args()


async def main():
    out = {"server": None, "channel": None, "messages": 0, "first": None, "last": None,
           "span_s": 0.0, "rate_hz": 0.0, "decode_errors": 0, "status": [],
           "official_checked": 0, "official_errors": [], "official_missing": set()}
    async with websockets.connect(a.url, subprotocols=["foxglove.websocket.v1"],
                                  max_size=None) as ws:
        assert ws.subprotocol == "foxglove.websocket.v1", ws.subprotocol
        channels = {}
        deadline = time.monotonic() + 20
        sub_id = 17
        # Wait for serverInfo and the topic's advertisement.
        while out["channel"] is None:
            m = await asyncio.wait_for(ws.recv(), timeout=max(0.1, deadline - time.monotonic()))
            if isinstance(m, bytes):
                continue
            op = json.loads(m)
            if op["op"] == "serverInfo":
                out["server"] = op["name"]
            elif op["op"] == "advertise":
                for c in op["channels"]:
                    channels[c["id"]] = c
                    if c["topic"] == a.topic:
                        out["channel"] = {k: c[k] for k in ("topic", "encoding", "schemaName", "schemaEncoding")}
                        json.loads(c["schema"])  # the schema is JSON Schema text
                        await ws.send(json.dumps({"op": "subscribe",
                                                  "subscriptions": [{"id": sub_id, "channelId": c["id"]}]}))
        t0 = None
        times = []
        end = time.monotonic() + a.seconds + 5
        while time.monotonic() < end:
            try:
                m = await asyncio.wait_for(ws.recv(), timeout=1.0)
            except asyncio.TimeoutError:
                continue
            if not isinstance(m, bytes):
                op = json.loads(m)
                if op["op"] == "status":
                    out["status"].append(op["message"])
                continue
            if m[0] != 0x01:
                continue
            sid, ts = struct.unpack_from("<IQ", m, 1)
            if sid != sub_id:
                out["decode_errors"] += 1
                continue
            try:
                msg = json.loads(m[13:])
            except ValueError:
                out["decode_errors"] += 1
                continue
            err, missing = foxglove_official.check(out["channel"]["schemaName"], msg)
            out["official_checked"] += 1
            out["official_missing"] |= missing
            if err and len(out["official_errors"]) < 3:
                out["official_errors"].append(err)
            now = time.monotonic()
            if t0 is None:
                t0 = now
                end = now + a.seconds
                out["first"] = msg
            out["last"] = msg
            out["messages"] += 1
            times.append(ts)
        if len(times) > 1:
            out["span_s"] = (times[-1] - times[0]) / 1e9
            out["rate_hz"] = (len(times) - 1) / out["span_s"] if out["span_s"] > 0 else 0.0
        await ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": [sub_id]}))
    out["official_missing"] = sorted(out["official_missing"])
    print(json.dumps(out))


asyncio.run(main())
