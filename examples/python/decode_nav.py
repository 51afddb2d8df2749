#!/usr/bin/env python3
"""Subscribe to a uavnav key with eclipse-zenoh and decode its payloads from the
published schema (schema/uavnav-v<N>.json) -- no field of any message is written here.

    pip install eclipse-zenoh==1.10.2
    python3 examples/python/decode_nav.py --connect tcp/127.0.0.1:7447 --count 5

Each payload is the 12-byte envelope (magic "UN", schema version u16 LE, message kind,
3 reserved bytes, sequence u32 LE) followed by the postcard body. The envelope's
version picks the schema file, its kind picks the type ("x-uavnav-messages"), and the
sample's Zenoh encoding (application/x-uavnav-postcard;kind=<Type>;v=<N>) must say the
same. The body is decoded by walking the type's JSON Schema: "x-postcard" names each
node's encoding, "x-postcard-fields" the field order, "x-postcard-index" enum variants
(rules in the file's "x-postcard-rules"). Prints one JSON line per sample.
"""
import argparse
import json
import pathlib
import struct
import sys
import time

import zenoh

SCHEMA_DIR = pathlib.Path(__file__).resolve().parents[2] / "schema"


class Body:
    """A cursor over postcard bytes."""

    def __init__(self, data):
        self.data, self.pos = data, 0

    def take(self, n):
        if self.pos + n > len(self.data):
            raise ValueError(f"body ends at byte {len(self.data)}, {n} more needed")
        b = self.data[self.pos:self.pos + n]
        self.pos += n
        return b

    def varint(self):
        value, shift = 0, 0
        while True:
            b = self.take(1)[0]
            value |= (b & 0x7F) << shift
            if b < 0x80:
                return value
            shift += 7
            if shift > 70:
                raise ValueError("varint longer than 10 bytes")


def decode(node, defs, body):
    """Decode one value of schema `node` from `body` (generic over the schema)."""
    if "$ref" in node:
        return decode(defs[node["$ref"].rsplit("/", 1)[-1]], defs, body)
    kind = node["x-postcard"]
    if kind == "u8":
        return body.take(1)[0]
    if kind in ("u16", "u32", "u64"):
        return body.varint()
    if kind == "i8":
        return struct.unpack("<b", body.take(1))[0]
    if kind in ("i16", "i32", "i64"):
        z = body.varint()
        return (z >> 1) ^ -(z & 1)  # zigzag
    if kind == "f32":
        return struct.unpack("<f", body.take(4))[0]
    if kind == "f64":
        return struct.unpack("<d", body.take(8))[0]
    if kind == "bool":
        b = body.take(1)[0]
        if b > 1:
            raise ValueError(f"bool byte {b}")
        return b == 1
    if kind == "str":
        return body.take(body.varint()).decode("utf-8")
    if kind == "option":
        tag = body.take(1)[0]
        if tag > 1:
            raise ValueError(f"option tag {tag}")
        return decode(node["anyOf"][0], defs, body) if tag else None
    if kind == "array":
        return [decode(node["items"], defs, body) for _ in range(node["minItems"])]
    if kind == "seq":
        return [decode(node["items"], defs, body) for _ in range(body.varint())]
    if kind == "tuple":
        return [decode(item, defs, body) for item in node["prefixItems"]]
    if kind == "struct":
        return {f: decode(node["properties"][f], defs, body) for f in node["x-postcard-fields"]}
    if kind == "enum":
        index = body.varint()
        variant = next((v for v in node["oneOf"] if v["x-postcard-index"] == index), None)
        if variant is None:
            raise ValueError(f"no variant {index} in {node.get('title')}")
        if "const" in variant:
            return variant["const"]
        name = variant["required"][0]
        return {name: decode(variant["properties"][name], defs, body)}
    if kind == "unit":
        return None
    raise ValueError(f"unknown x-postcard kind {kind!r}")


_schemas = {}


def schema_for(version):
    if version not in _schemas:
        path = SCHEMA_DIR / f"uavnav-v{version}.json"
        if not path.exists():
            raise ValueError(f"schema version {version}: no {path}")
        _schemas[version] = json.loads(path.read_text())
    return _schemas[version]


def decode_payload(data, encoding=None):
    """(type name, header, message) of one envelope."""
    if len(data) < 12:
        raise ValueError(f"{len(data)} bytes, shorter than the envelope")
    magic, version, kind = data[0:2], struct.unpack("<H", data[2:4])[0], data[4]
    doc = schema_for(version)
    env = {f["name"]: f for f in doc["x-uavnav-envelope"]["fields"]}
    if magic.decode("ascii", "replace") != env["magic"]["value"]:
        raise ValueError(f"magic {magic!r}")
    if version != doc["x-uavnav-schema-version"]:
        raise ValueError(f"{doc['$id']} describes version {doc['x-uavnav-schema-version']}")
    seq_f = env["seq"]
    seq = struct.unpack("<I", data[seq_f["offset"]:seq_f["offset"] + seq_f["size"]])[0]
    name = next((n for n, m in doc["x-uavnav-messages"].items() if m["kind"] == kind), None)
    if name is None:
        raise ValueError(f"unknown message kind {kind}")
    if encoding is not None and encoding != doc["x-uavnav-messages"][name]["zenoh_encoding"]:
        raise ValueError(f"encoding {encoding!r} but the envelope carries {name} v{version}")
    body = Body(data[doc["x-uavnav-envelope"]["length"]:])
    msg = decode({"$ref": f"#/$defs/{name}"}, doc["$defs"], body)
    if body.pos != len(body.data):
        raise ValueError(f"{len(body.data) - body.pos} bytes after the {name} body")
    return name, {"version": version, "kind": kind, "seq": seq}, msg


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--connect", action="append", default=[], help="Zenoh endpoint (repeatable)")
    ap.add_argument("--mode", default="client", choices=["client", "peer"])
    ap.add_argument("--vehicle", default="ul-01")
    ap.add_argument("--key", help="key expression (default uavnav/<vehicle>/nav/selected)")
    ap.add_argument("--count", type=int, default=0, help="stop after N samples (0: run on)")
    ap.add_argument("--timeout", type=float, default=30.0, help="give up after this many s")
    a = ap.parse_args()
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(a.mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if a.connect:
        conf.insert_json5("connect/endpoints", json.dumps(a.connect))
    key = a.key or f"uavnav/{a.vehicle}/nav/selected"
    with zenoh.open(conf) as session:
        sub = session.declare_subscriber(key)
        n, t_end = 0, time.monotonic() + a.timeout
        while a.count == 0 or n < a.count:
            if time.monotonic() > t_end:
                print(f"timeout: {n} samples on {key} in {a.timeout} s", file=sys.stderr)
                return 1
            sample = sub.try_recv()
            if sample is None:
                time.sleep(0.01)
                continue
            encoding = str(sample.encoding)
            name, header, msg = decode_payload(sample.payload.to_bytes(), encoding)
            ts = sample.timestamp
            print(json.dumps({
                "key": str(sample.key_expr),
                "encoding": encoding,
                "timestamp": ts.get_time().isoformat() if ts is not None else None,
                "type": name,
                "header": header,
                "msg": msg,
            }), flush=True)
            n += 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
