//! The published, machine-readable schema of every bus message (feature `std`).
//!
//! [`document`] is a JSON Schema (draft 2020-12) generated from the Rust types of
//! [`crate::msg`] and checked in as `schema/uavnav-v<SCHEMA_VERSION>.json`; a test
//! regenerates it and fails on any difference, so it cannot drift from the types.
//!
//! It serves two readers:
//! - **JSON**: `$defs/<Type>` validates the `serde_json` form of a message (what MCAP
//!   recordings and JSON tools carry: structs as objects, `Option` as value or `null`,
//!   enums externally tagged — a unit variant as its name, others as `{"Name": …}`).
//! - **postcard** (the Zenoh payloads): every schema node carries an `x-postcard` keyword
//!   naming its encoding (`u8`…`u64`, `i8`…`i64`, `f32`, `f64`, `bool`, `str`, `option`,
//!   `array`, `seq`, `tuple`, `struct`, `enum`, `unit`), structs list their fields in
//!   wire order in `x-postcard-fields` and enum variants carry their index in
//!   `x-postcard-index`; the document's `x-postcard-rules` says how each is encoded and
//!   `x-uavnav-envelope` describes the 12-byte header. That is all a generic decoder
//!   needs (`examples/python/decode_nav.py` is one).
//!
//! The layout comes from `serde-reflection`, which traces the types through serde's own
//! data model — the model postcard encodes — so field order, integer widths, fixed array
//! lengths and variant indices are those postcard uses, not a second description of them.
//! JSON Schema was chosen over `.proto`: the payloads are postcard, not protobuf, so a
//! `.proto` would describe a wire format nobody sends; JSON Schema describes the JSON form
//! exactly (the MCAP channels and Foxglove use it) and takes the postcard layout as
//! annotation keywords that validators ignore.

use serde_json::{json, Map, Value};
use serde_reflection::{
    ContainerFormat, Format, Named, Registry, Samples, Tracer, TracerConfig, VariantFormat,
};

use super::{postcard_encoding, MsgKind, HEADER_LEN, MAGIC, SCHEMA_VERSION};
use crate::msg::{
    BaroReference, BaroSample, FixType, GnssFix, HealthState, Heartbeat, ImuBatch, ImuData,
    ImuSample, MagSample, NavState, NodeRole, SelectReason, SelectedNav, SolutionStatus,
    VibrationMetrics,
};

/// Errors of schema generation (a type serde-reflection cannot trace).
#[derive(Debug, thiserror::Error)]
#[error("schema generation: {0}")]
pub struct SchemaError(String);

/// File name of the published schema of this build: `uavnav-v<SCHEMA_VERSION>.json`.
pub fn file_name() -> String {
    format!("uavnav-v{SCHEMA_VERSION}.json")
}

/// The message kinds carried as envelopes, with the key patterns they travel on.
pub const TOPICS: [(MsgKind, &[&str]); 9] = [
    (MsgKind::Imu, &["uavnav/{vehicle}/raw/imu"]),
    (MsgKind::ImuBatch, &["uavnav/{vehicle}/raw/imu_batch"]),
    (MsgKind::Mag, &["uavnav/{vehicle}/raw/mag"]),
    (MsgKind::Baro, &["uavnav/{vehicle}/raw/baro"]),
    (MsgKind::Gnss, &["uavnav/{vehicle}/raw/gnss"]),
    (MsgKind::Vibration, &["uavnav/{vehicle}/raw/vibration"]),
    (
        MsgKind::Nav,
        &[
            "uavnav/{vehicle}/nav/{estimator}",
            "uavnav/{vehicle}/cmd/{estimator}/latest",
        ],
    ),
    (MsgKind::SelectedNav, &["uavnav/{vehicle}/nav/selected"]),
    (MsgKind::Heartbeat, &["uavnav/{vehicle}/health/{node}"]),
];

/// The serde data model of every message type, by type name.
pub fn registry() -> Result<Registry, SchemaError> {
    let e = |e: serde_reflection::Error| SchemaError(e.to_string());
    let mut t = Tracer::new(TracerConfig::default());
    let samples = Samples::new();
    macro_rules! trace {
        ($($ty:ty),*) => {$(
            t.trace_type::<$ty>(&samples).map_err(e)?;
        )*};
    }
    // Enums first, each on its own: a nested enum is traced one variant per pass, and only
    // a top-level trace repeats until every variant is seen. A new enum missing here makes
    // `registry()` fail with its name (never a silently partial schema).
    trace!(
        ImuData,
        FixType,
        SolutionStatus,
        BaroReference,
        SelectReason,
        NodeRole,
        HealthState
    );
    trace!(
        ImuSample,
        ImuBatch,
        MagSample,
        BaroSample,
        GnssFix,
        VibrationMetrics,
        NavState,
        SelectedNav,
        Heartbeat
    );
    t.registry().map_err(e)
}

fn int(x: &str, lo: i128, hi: i128) -> Value {
    let n = |v: i128| -> Value {
        if v < 0 {
            json!(v as i64)
        } else {
            json!(v as u64)
        }
    };
    json!({"type": "integer", "minimum": n(lo), "maximum": n(hi), "x-postcard": x})
}

fn format_schema(f: &Format) -> Result<Value, SchemaError> {
    Ok(match f {
        Format::TypeName(n) => json!({ "$ref": format!("#/$defs/{n}") }),
        Format::Unit => json!({"type": "null", "x-postcard": "unit"}),
        Format::Bool => json!({"type": "boolean", "x-postcard": "bool"}),
        Format::U8 => int("u8", 0, u8::MAX.into()),
        Format::U16 => int("u16", 0, u16::MAX.into()),
        Format::U32 => int("u32", 0, u32::MAX.into()),
        Format::U64 => int("u64", 0, u64::MAX.into()),
        Format::I8 => int("i8", i8::MIN.into(), i8::MAX.into()),
        Format::I16 => int("i16", i16::MIN.into(), i16::MAX.into()),
        Format::I32 => int("i32", i32::MIN.into(), i32::MAX.into()),
        Format::I64 => int("i64", i64::MIN.into(), i64::MAX.into()),
        Format::F32 => json!({"type": "number", "x-postcard": "f32"}),
        Format::F64 => json!({"type": "number", "x-postcard": "f64"}),
        Format::Str => json!({"type": "string", "x-postcard": "str"}),
        Format::Option(inner) => json!({
            "anyOf": [format_schema(inner)?, {"type": "null"}],
            "x-postcard": "option",
        }),
        Format::Seq(inner) => json!({
            "type": "array", "items": format_schema(inner)?, "x-postcard": "seq",
        }),
        Format::TupleArray { content, size } => json!({
            "type": "array",
            "items": format_schema(content)?,
            "minItems": size,
            "maxItems": size,
            "x-postcard": "array",
        }),
        Format::Tuple(items) => {
            let items = items
                .iter()
                .map(format_schema)
                .collect::<Result<Vec<_>, _>>()?;
            json!({
                "type": "array",
                "minItems": items.len(),
                "maxItems": items.len(),
                "prefixItems": items,
                "items": false,
                "x-postcard": "tuple",
            })
        }
        other => return Err(SchemaError(format!("no schema for serde format {other:?}"))),
    })
}

fn struct_schema(fields: &[Named<Format>]) -> Result<Value, SchemaError> {
    let mut props = Map::new();
    for f in fields {
        props.insert(f.name.clone(), format_schema(&f.value)?);
    }
    let names: Vec<&str> = fields.iter().map(|f| f.name.as_str()).collect();
    Ok(json!({
        "type": "object",
        "properties": props,
        "required": names,
        "additionalProperties": false,
        "x-postcard": "struct",
        "x-postcard-fields": names,
    }))
}

fn container_schema(name: &str, c: &ContainerFormat) -> Result<Value, SchemaError> {
    let mut v = match c {
        ContainerFormat::UnitStruct => json!({"type": "null", "x-postcard": "unit"}),
        ContainerFormat::NewTypeStruct(f) => format_schema(f)?,
        ContainerFormat::TupleStruct(fs) => format_schema(&Format::Tuple(fs.clone()))?,
        ContainerFormat::Struct(fields) => struct_schema(fields)?,
        ContainerFormat::Enum(variants) => {
            let mut one_of = Vec::new();
            for (index, Named { name, value }) in variants {
                let body = match value {
                    VariantFormat::Unit => None,
                    VariantFormat::NewType(f) => Some(format_schema(f)?),
                    VariantFormat::Tuple(fs) => Some(format_schema(&Format::Tuple(fs.clone()))?),
                    VariantFormat::Struct(fields) => Some(struct_schema(fields)?),
                    VariantFormat::Variable(_) => {
                        return Err(SchemaError(format!("variant {name} was not traced")))
                    }
                };
                one_of.push(match body {
                    None => json!({"const": name, "x-postcard-index": index}),
                    Some(b) => json!({
                        "type": "object",
                        "properties": { name.as_str(): b },
                        "required": [name],
                        "additionalProperties": false,
                        "x-postcard-index": index,
                    }),
                });
            }
            json!({"oneOf": one_of, "x-postcard": "enum"})
        }
    };
    if let Some(o) = v.as_object_mut() {
        o.insert("title".into(), json!(name));
    }
    Ok(v)
}

/// How postcard encodes each `x-postcard` kind (the document's `x-postcard-rules`).
const RULES: [(&str, &str); 14] = [
    ("u8", "one byte"),
    ("u16 u32 u64", "unsigned LEB128 varint: 7 bits per byte, least significant group first, high bit 1 on every byte but the last"),
    ("i8", "one byte, two's complement"),
    ("i16 i32 i64", "zigzag ((n << 1) ^ (n >> (bits-1)), so 0,-1,1,-2 → 0,1,2,3) then an unsigned varint"),
    ("f32 f64", "IEEE 754, little-endian, 4 / 8 bytes"),
    ("bool", "one byte, 0 or 1"),
    ("str", "varint byte length, then UTF-8 bytes"),
    ("option", "one byte: 0 = null (nothing follows), 1 = present (the value of anyOf[0] follows)"),
    ("array", "exactly minItems values, no length prefix ([T; N])"),
    ("seq", "varint count, then the values"),
    ("tuple", "the prefixItems values in order, no length prefix"),
    ("struct", "the fields in x-postcard-fields order, no names, no tags, no padding"),
    ("enum", "varint variant index (x-postcard-index of a oneOf entry), then that variant's value: nothing for a `const` variant, else the value of its only property"),
    ("unit", "nothing"),
];

/// The whole published schema document.
pub fn document() -> Result<Value, SchemaError> {
    let reg = registry()?;
    let mut defs = Map::new();
    for (name, c) in &reg {
        defs.insert(name.clone(), container_schema(name, c)?);
    }
    // A bounded sequence (`heapless::Vec`) traces as an unbounded one: give its bounds.
    if let Some(s) = defs
        .get_mut("ImuBatch")
        .and_then(|d| d.pointer_mut("/properties/samples"))
        .and_then(Value::as_object_mut)
    {
        s.insert("minItems".into(), json!(1));
        s.insert("maxItems".into(), json!(crate::msg::IMU_BATCH_MAX));
    }
    let mut messages = Map::new();
    for (kind, keys) in TOPICS {
        if !defs.contains_key(kind.name()) {
            return Err(SchemaError(format!("{} was not traced", kind.name())));
        }
        messages.insert(
            kind.name().into(),
            json!({
                "kind": kind as u8,
                "keys": keys,
                "zenoh_encoding": postcard_encoding(kind),
                "schema": { "$ref": format!("#/$defs/{}", kind.name()) },
            }),
        );
    }
    let rules: Map<String, Value> = RULES
        .iter()
        .map(|(k, v)| (k.to_string(), json!(v)))
        .collect();
    let magic = core::str::from_utf8(&MAGIC).unwrap_or("UN");
    Ok(json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": file_name(),
        "title": format!("uavnav bus messages, schema version {SCHEMA_VERSION}"),
        "description": "Every Zenoh payload of a uavnav message is the 12-byte envelope \
            (x-uavnav-envelope) followed by the postcard encoding of the type named by the \
            envelope's kind (x-uavnav-messages); $defs/<Type> is that type's JSON form, \
            annotated with its postcard layout (x-postcard, x-postcard-fields, \
            x-postcard-index; see x-postcard-rules). Generated from the Rust types \
            (common::msg) by common::wire::schema; do not edit.",
        "x-uavnav-schema-version": SCHEMA_VERSION,
        "x-uavnav-envelope": {
            "length": HEADER_LEN,
            "fields": [
                {"name": "magic", "offset": 0, "size": 2, "value": magic},
                {"name": "schema_version", "offset": 2, "size": 2, "type": "u16 little-endian",
                 "value": SCHEMA_VERSION},
                {"name": "kind", "offset": 4, "size": 1, "type": "u8",
                 "description": "x-uavnav-messages.<Type>.kind"},
                {"name": "reserved", "offset": 5, "size": 3, "value": 0},
                {"name": "seq", "offset": 8, "size": 4, "type": "u32 little-endian",
                 "description": "per-publisher sequence number, +1 per message"},
            ],
            "body": "postcard, from byte 12 to the end (no trailing bytes)",
        },
        "x-postcard-rules": rules,
        "x-uavnav-messages": messages,
        "x-uavnav-json": {
            "uavnav/{vehicle}/status/{node}": "JSON object (application/json), node statistics",
            "uavnav/{vehicle}/sim/truth": "JSON object (application/json), simulator truth",
            "uavnav/{vehicle}/cmd/{node}/{verb}": "queryable: JSON body (optional) → JSON reply (application/json) on the concrete key, or an error text (text/plain)",
            "uavnav/{vehicle}/alive/{node}": "liveliness token, no payload",
        },
        "$defs": defs,
    }))
}

/// The document as checked in: pretty JSON with a final newline.
pub fn document_text() -> Result<String, SchemaError> {
    let mut s =
        serde_json::to_string_pretty(&document()?).map_err(|e| SchemaError(e.to_string()))?;
    s.push('\n');
    Ok(s)
}

fn inline(v: &Value, defs: &Map<String, Value>, depth: usize) -> Value {
    match v {
        Value::Object(o) => {
            if let Some(Value::String(r)) = o.get("$ref") {
                if let Some(d) = r.strip_prefix("#/$defs/").and_then(|n| defs.get(n)) {
                    if depth < 16 {
                        return inline(d, defs, depth + 1);
                    }
                }
            }
            Value::Object(
                o.iter()
                    .map(|(k, x)| (k.clone(), inline(x, defs, depth)))
                    .collect(),
            )
        }
        Value::Array(a) => Value::Array(a.iter().map(|x| inline(x, defs, depth)).collect()),
        other => other.clone(),
    }
}

/// A self-contained JSON Schema of one message type's JSON form (every `$ref`
/// inlined: what an MCAP `jsonschema` channel or a Foxglove advertisement carries).
pub fn message_schema(kind: MsgKind) -> Result<Value, SchemaError> {
    let doc = document()?;
    let defs = doc
        .get("$defs")
        .and_then(Value::as_object)
        .cloned()
        .unwrap_or_default();
    let root = defs
        .get(kind.name())
        .ok_or_else(|| SchemaError(format!("no schema for {}", kind.name())))?;
    let mut v = inline(root, &defs, 0);
    if let Some(o) = v.as_object_mut() {
        o.insert(
            "$schema".into(),
            json!("https://json-schema.org/draft/2020-12/schema"),
        );
        o.insert(
            "description".into(),
            json!(format!(
                "uavnav {} (schema version {SCHEMA_VERSION}), JSON form; see {}",
                kind.name(),
                file_name()
            )),
        );
    }
    Ok(v)
}
