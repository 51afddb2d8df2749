#!/usr/bin/env python3
"""Read a uavnav MCAP recording with the Python `mcap` library and no uavnav code: every
channel's messages decode as their message encoding says (JSON via json.loads) and validate
against the channel's JSON Schema (jsonschema); messages on `foxglove.*` schemas also parse
as Foxglove's own published definition of that schema (foxglove_official.py); LocationFix
channels carry the flight's positions; the metadata records are there. Prints one JSON object; exits 1 on a failure."""
import collections
import json
import sys

import jsonschema
from mcap.reader import make_reader

import foxglove_official

path = sys.argv[1]
failures = []
channels = collections.defaultdict(lambda: {"n": 0, "schema": None, "encoding": None,
                                            "schema_encoding": None, "invalid": 0,
                                            "official_checked": 0, "official_missing": set()})
fixes = collections.defaultdict(list)
validators = {}
with open(path, "rb") as f:
    reader = make_reader(f)
    summary = reader.get_summary()
    for schema, channel, message in reader.iter_messages():
        c = channels[channel.topic]
        c["n"] += 1
        c["encoding"] = channel.message_encoding
        c["schema"] = schema.name if schema else None
        c["schema_encoding"] = schema.encoding if schema else None
        if channel.message_encoding != "json":
            failures.append(f"{channel.topic}: message encoding {channel.message_encoding}")
            continue
        msg = json.loads(message.data)
        if schema is None or schema.encoding != "jsonschema":
            failures.append(f"{channel.topic}: no jsonschema")
            continue
        v = validators.get(schema.id)
        if v is None:
            v = validators[schema.id] = jsonschema.Draft202012Validator(json.loads(schema.data))
        # Validate a sample of every channel (all of the low-rate ones).
        if c["n"] <= 50 or c["n"] % 25 == 0:
            errs = list(v.iter_errors(msg))
            if errs:
                c["invalid"] += 1
                if c["invalid"] == 1:
                    failures.append(f"{channel.topic}: {errs[0].message}")
            if schema.name.startswith("foxglove."):
                err, missing = foxglove_official.check(schema.name, msg)
                c["official_checked"] += 1
                c["official_missing"] |= missing
                if err:
                    c["invalid"] += 1
                    if c["invalid"] == 1:
                        failures.append(f"{channel.topic}: Foxglove's definition: {err}")
        if schema.name == "foxglove.LocationFix":
            fixes[channel.topic].append((msg["latitude"], msg["longitude"], msg["altitude"],
                                         msg["position_covariance"][0], msg["position_covariance_type"]))
    meta = {}
    for rec in reader.iter_metadata():
        meta[rec.name] = dict(rec.metadata)
for c in channels.values():
    c["official_missing"] = sorted(c["official_missing"])
out = {
    "channels": channels,
    "fixes": {t: {"n": len(v), "lat": [min(x[0] for x in v), max(x[0] for x in v)],
                  "lon": [min(x[1] for x in v), max(x[1] for x in v)],
                  "var_e_max": max(x[3] for x in v), "cov_types": sorted({x[4] for x in v})}
              for t, v in fixes.items() if v},
    "metadata": meta,
    "failures": failures,
}
print(json.dumps(out))
sys.exit(1 if failures else 0)
