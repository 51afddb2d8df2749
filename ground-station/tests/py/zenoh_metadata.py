#!/usr/bin/env python3
"""Independent check of the Zenoh metadata with the eclipse-zenoh client: a wildcard query
of cmd/*/status gathers every node's reply (each on its concrete key), and the samples of
every key carry an encoding and a timestamp. Prints one JSON object; the Rust test asserts."""
import argparse
import collections
import json
import time

import zenoh

ap = argparse.ArgumentParser()
ap.add_argument("--connect", required=True)
ap.add_argument("--vehicle", default="ul-01")
ap.add_argument("--seconds", type=float, default=2.0)
a = ap.parse_args()

conf = zenoh.Config()
conf.insert_json5("mode", '"client"')
conf.insert_json5("scouting/multicast/enabled", "false")
conf.insert_json5("connect/endpoints", json.dumps([a.connect]))
out = {"replies": [], "errors": [], "keys": {}}
with zenoh.open(conf) as s:
    for r in s.get(f"uavnav/{a.vehicle}/cmd/*/status", timeout=5.0):
        if r.ok is not None:
            body = json.loads(r.ok.payload.to_bytes())
            out["replies"].append({"key": str(r.ok.key_expr), "encoding": str(r.ok.encoding),
                                   "is_object": isinstance(body, dict)})
        else:
            out["errors"].append(r.err.payload.to_bytes().decode("utf-8", "replace"))
    seen = collections.defaultdict(lambda: {"n": 0, "encodings": set(), "timestamped": 0})
    def on(sample):
        k = seen[str(sample.key_expr)]
        k["n"] += 1
        k["encodings"].add(str(sample.encoding))
        if sample.timestamp is not None:
            k["timestamped"] += 1
    sub = s.declare_subscriber(f"uavnav/{a.vehicle}/**", on)
    time.sleep(a.seconds)
    sub.undeclare()
    out["keys"] = {k: {"n": v["n"], "encodings": sorted(v["encodings"]), "timestamped": v["timestamped"]}
                   for k, v in seen.items()}
print(json.dumps(out))
