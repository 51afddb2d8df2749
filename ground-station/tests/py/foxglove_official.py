"""Check a JSON message on a `foxglove.*` channel against Foxglove's own definition of that
schema, from Foxglove's published package `foxglove-schemas-protobuf` (pip), not from the
JSON Schema we embed: every field we send must exist in Foxglove's message with a
compatible type (strict protobuf JSON parsing: an unknown field or a string where a number
belongs is an error, and so is an enum value Foxglove does not name), nested messages recursively.

Foxglove's JSON encoding differs from protobuf's canonical JSON in one place: times are
`{"sec": s, "nsec": ns}` objects, not RFC 3339 strings; they are converted (and
range-checked) before parsing. Fields of Foxglove's message that we leave out are
listed, not failed: proto3 fields are optional and Foxglove reads them as defaults."""
import importlib

from google.protobuf import json_format
from google.protobuf.descriptor import FieldDescriptor
from google.protobuf.timestamp_pb2 import Timestamp
from google.protobuf.duration_pb2 import Duration


def official_class(schema_name):
    """The protobuf class Foxglove publishes for `foxglove.<Name>`."""
    if not schema_name.startswith("foxglove."):
        return None
    name = schema_name.split(".", 1)[1]
    mod = importlib.import_module(f"foxglove_schemas_protobuf.{name}_pb2")
    return getattr(mod, name)


def _repeated(f):
    # protobuf ≥ 6 has `is_repeated` (and 7 dropped `label`); older releases only `label`.
    r = getattr(f, "is_repeated", None)
    return r if r is not None else f.label == FieldDescriptor.LABEL_REPEATED


def _convert(value, desc, path, missing):
    """Foxglove JSON → protobuf JSON for message `desc`; records fields we leave out."""
    if not isinstance(value, dict):
        raise ValueError(f"{path}: expected an object for {desc.full_name}, got {type(value).__name__}")
    if desc.full_name in ("google.protobuf.Timestamp", "google.protobuf.Duration"):
        if set(value) != {"sec", "nsec"}:
            raise ValueError(f"{path}: time must be {{sec, nsec}}, got keys {sorted(value)}")
        sec, nsec = value["sec"], value["nsec"]
        if not (isinstance(sec, int) and isinstance(nsec, int) and 0 <= nsec < 1_000_000_000):
            raise ValueError(f"{path}: bad time {value}")
        t = Timestamp(seconds=sec, nanos=nsec) if desc.full_name.endswith("Timestamp") \
            else Duration(seconds=sec, nanos=nsec)
        return t.ToJsonString()
    out = {}
    for f in desc.fields:
        if f.name not in value:
            missing.add(f"{path}.{f.name}" if path else f.name)
    for k, v in value.items():
        f = desc.fields_by_name.get(k)
        if f is None:
            raise ValueError(f"{path}.{k}: not a field of {desc.full_name}")
        if f.type == FieldDescriptor.TYPE_MESSAGE:
            if _repeated(f):
                if not isinstance(v, list):
                    raise ValueError(f"{path}.{k}: expected a list")
                out[k] = [_convert(x, f.message_type, f"{path}.{k}[{i}]", missing)
                          for i, x in enumerate(v)]
            else:
                out[k] = _convert(v, f.message_type, f"{path}.{k}", missing)
        else:
            if f.type == FieldDescriptor.TYPE_ENUM:
                # proto3 enums are open; Foxglove's panels know only the named values.
                vals = v if isinstance(v, list) else [v]
                for x in vals:
                    if x not in f.enum_type.values_by_number:
                        raise ValueError(f"{path}.{k}: {x!r} is not a value of {f.enum_type.full_name}")
            out[k] = v
    return out


def check(schema_name, msg):
    """(error or None, fields of Foxglove's message the message leaves out)."""
    cls = official_class(schema_name)
    if cls is None:
        return None, set()
    missing = set()
    try:
        pb = _convert(msg, cls.DESCRIPTOR, "", missing)
        json_format.ParseDict(pb, cls(), ignore_unknown_fields=False)
    except (ValueError, json_format.ParseError) as e:
        return f"{schema_name}: {e}", missing
    return None, missing
