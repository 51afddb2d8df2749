//! The published schema `schema/uavnav-v<SCHEMA_VERSION>.json` is what the types generate
//! (it cannot drift), and it really describes the postcard payloads: a decoder that knows
//! only the file decodes every message type — every enum variant, options present and
//! absent — into exactly the JSON `serde_json` makes of the value.
//!
//! After an intended change of `common::msg`: regenerate with
//! `UAVNAV_BLESS_SCHEMA=1 cargo test -p uavnav-common --test schema_file`, and if old
//! payloads no longer decode, bump `wire::SCHEMA_VERSION` (a new file; keep the old one).
#![cfg(feature = "std")]

use std::path::PathBuf;

use common::msg::*;
use common::wire::{self, schema, Message, MsgKind, HEADER_LEN, SCHEMA_VERSION};
use serde_json::{Map, Value};

fn file() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../schema")
        .join(schema::file_name())
}

#[test]
fn checked_in_schema_is_what_the_types_generate() {
    let generated = schema::document_text().unwrap();
    let path = file();
    if std::env::var_os("UAVNAV_BLESS_SCHEMA").is_some() {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, &generated).unwrap();
    }
    let on_disk = std::fs::read_to_string(&path).unwrap_or_else(|e| {
        panic!(
            "{}: {e} — generate it with UAVNAV_BLESS_SCHEMA=1 cargo test -p uavnav-common --test schema_file",
            path.display()
        )
    });
    assert!(
        on_disk == generated,
        "{} differs from the types of common::msg: regenerate it with \
         UAVNAV_BLESS_SCHEMA=1 cargo test -p uavnav-common --test schema_file (and bump \
         wire::SCHEMA_VERSION if the payloads changed incompatibly)",
        path.display()
    );
    let doc: Value = serde_json::from_str(&on_disk).unwrap();
    assert_eq!(doc["x-uavnav-schema-version"], SCHEMA_VERSION);
    assert_eq!(doc["x-uavnav-envelope"]["length"], HEADER_LEN);
    for k in MsgKind::ALL.into_iter().filter(|k| *k != MsgKind::Json) {
        let m = &doc["x-uavnav-messages"][k.name()];
        assert_eq!(m["kind"], k as u8, "{}", k.name());
        assert_eq!(m["zenoh_encoding"], wire::postcard_encoding(k));
        assert!(doc["$defs"][k.name()].is_object());
    }
}

// ---- a decoder that knows nothing but the schema file ----

struct Cur<'a>(&'a [u8]);

impl Cur<'_> {
    fn take(&mut self, n: usize) -> &[u8] {
        assert!(self.0.len() >= n, "body too short");
        let (a, b) = self.0.split_at(n);
        self.0 = b;
        a
    }
    fn varint(&mut self) -> u64 {
        let mut v = 0u64;
        for shift in (0..70).step_by(7) {
            let b = self.take(1)[0];
            v |= u64::from(b & 0x7f) << shift;
            if b < 0x80 {
                return v;
            }
        }
        panic!("varint too long")
    }
}

fn decode(node: &Value, defs: &Map<String, Value>, c: &mut Cur) -> Value {
    if let Some(r) = node.get("$ref").and_then(Value::as_str) {
        let name = r.rsplit('/').next().unwrap();
        return decode(&defs[name], defs, c);
    }
    let kind = node["x-postcard"]
        .as_str()
        .unwrap_or_else(|| panic!("no x-postcard: {node}"));
    match kind {
        "u8" => Value::from(c.take(1)[0]),
        "u16" | "u32" | "u64" => Value::from(c.varint()),
        "i8" => Value::from(c.take(1)[0] as i8),
        "i16" | "i32" | "i64" => {
            let z = c.varint();
            Value::from((z >> 1) as i64 ^ -((z & 1) as i64))
        }
        "f32" => Value::from(f32::from_le_bytes(c.take(4).try_into().unwrap())),
        "f64" => Value::from(f64::from_le_bytes(c.take(8).try_into().unwrap())),
        "bool" => Value::from(c.take(1)[0] == 1),
        "str" => {
            let n = c.varint() as usize;
            Value::from(std::str::from_utf8(c.take(n)).unwrap())
        }
        "option" => match c.take(1)[0] {
            0 => Value::Null,
            1 => decode(&node["anyOf"][0], defs, c),
            t => panic!("option tag {t}"),
        },
        "array" => (0..node["minItems"].as_u64().unwrap())
            .map(|_| decode(&node["items"], defs, c))
            .collect(),
        "seq" => (0..c.varint())
            .map(|_| decode(&node["items"], defs, c))
            .collect(),
        "tuple" => node["prefixItems"]
            .as_array()
            .unwrap()
            .iter()
            .map(|n| decode(n, defs, c))
            .collect(),
        "struct" => {
            let mut m = Map::new();
            for f in node["x-postcard-fields"].as_array().unwrap() {
                let f = f.as_str().unwrap();
                m.insert(f.into(), decode(&node["properties"][f], defs, c));
            }
            Value::Object(m)
        }
        "enum" => {
            let i = c.varint();
            let v = node["oneOf"]
                .as_array()
                .unwrap()
                .iter()
                .find(|v| v["x-postcard-index"] == i)
                .unwrap_or_else(|| panic!("no variant {i}"));
            if let Some(k) = v.get("const") {
                return k.clone();
            }
            let name = v["required"][0].as_str().unwrap();
            let mut m = Map::new();
            m.insert(name.into(), decode(&v["properties"][name], defs, c));
            Value::Object(m)
        }
        "unit" => Value::Null,
        other => panic!("unknown x-postcard {other}"),
    }
}

fn check<T: Message>(doc: &Value, msg: &T) {
    let bytes = wire::encode(msg, 42);
    let kind = bytes[4];
    let (name, _) = doc["x-uavnav-messages"]
        .as_object()
        .unwrap()
        .iter()
        .find(|(_, m)| m["kind"] == kind)
        .expect("kind in the schema");
    let defs = doc["$defs"].as_object().unwrap();
    let mut c = Cur(&bytes[HEADER_LEN..]);
    let got = decode(&defs[name.as_str()], defs, &mut c);
    assert!(c.0.is_empty(), "{name}: {} bytes left", c.0.len());
    assert_eq!(got, serde_json::to_value(msg).unwrap(), "{name}");
}

fn nav(with_options: bool, baro: BaroReference) -> NavState {
    fn some_if<T>(on: bool, v: T) -> Option<T> {
        on.then_some(v)
    }
    let w = with_options;
    NavState {
        t_us: 1_234_567_890_123,
        estimator_id: name("eskf-a").unwrap(),
        variant: name("eskf").unwrap(),
        status: SolutionStatus::Degraded,
        flags: NavFlags(0x1_2345),
        quat_nb: [0.9, 0.1, -0.3, 0.2],
        roll_deg: -12.5,
        pitch_deg: 3.25,
        yaw_deg: 359.5,
        vel_ned_mps: [12.0, -3.5, 0.25],
        vel_body_mps: [1.0, 2.0, 3.0],
        lat_deg: 49.123_456_789,
        lon_deg: -16.987_654_321,
        height_m: -12.5,
        rate_body_rad_s: [0.01, -0.02, 0.03],
        accel_body_mps2: [0.1, 0.2, -9.8],
        gyro_bias_rad_s: [1e-5, -2e-5, 3e-5],
        accel_bias_mps2: [0.01, 0.0, -0.02],
        baro_ref: baro,
        mag_earth_ut: some_if(w, [20.0, 1.5, 45.0]),
        mag_bias_ut: some_if(w, [-1.0, 2.0, 0.5]),
        wind_ne_mps: some_if(w, [3.0, -4.0]),
        sigma: NavSigma {
            pos_ned_m: [1.5, 1.6, 2.5],
            vel_ned_mps: [0.1, 0.1, 0.2],
            att_rad: [0.01, 0.01, 0.05],
            gyro_bias_rad_s: [1e-4; 3],
            accel_bias_mps2: [1e-3; 3],
            baro_ref: 12.5,
        },
        test_ratios: TestRatios {
            gnss_pos: some_if(w, 0.31),
            gnss_vel: Some(1.25),
            height: None,
            heading: some_if(w, 0.05),
            mag: some_if(w, 2.5),
        },
        resets: ResetCounters {
            attitude: 1,
            vel_ne: 2,
            vel_d: 3,
            pos_ne: 300,
            pos_d: 65_535,
            reinit: 0,
        },
        rejected_inputs: 1_000_000,
    }
}

#[test]
fn a_decoder_that_reads_only_the_file_decodes_every_message() {
    let doc: Value = serde_json::from_str(&std::fs::read_to_string(file()).unwrap()).unwrap();
    for (opts, baro) in [
        (true, BaroReference::P0Pa(101_325.0)),
        (false, BaroReference::OffsetM(-3.5)),
        (true, BaroReference::None),
    ] {
        let n = nav(opts, baro);
        check(&doc, &n);
        for reason in [
            SelectReason::Initial,
            SelectReason::SourceTimeout,
            SelectReason::Manual,
        ] {
            check(
                &doc,
                &SelectedNav {
                    nav: n.clone(),
                    switches: 300,
                    reason,
                    manual: reason == SelectReason::Manual,
                },
            );
        }
    }
    for data in [
        ImuData::Rate {
            gyro_rad_s: [0.1, -0.2, 0.3],
            accel_mps2: [0.0, 0.5, -9.81],
        },
        ImuData::Delta {
            dt_s: 0.005,
            dtheta_rad: [1e-4, 2e-4, -3e-4],
            dvel_mps: [0.0, 0.0, -0.049],
        },
    ] {
        for temp_c in [Some(-5.5), None] {
            check(
                &doc,
                &ImuSample {
                    t_us: u64::MAX,
                    data,
                    temp_c,
                    clip: ClipFlags(ClipFlags::ACCEL_Z | ClipFlags::GYRO_X),
                },
            );
            // A batch of both forms (a sequence of structs with a nested enum).
            let mut b = ImuBatch::default();
            for i in 0..3u64 {
                b.samples
                    .push(ImuSample {
                        t_us: 1_000 + 5_000 * i,
                        data,
                        temp_c,
                        clip: ClipFlags(0),
                    })
                    .unwrap();
            }
            check(&doc, &b);
        }
    }
    let batch = &doc["$defs"]["ImuBatch"]["properties"]["samples"];
    assert_eq!(batch["maxItems"], IMU_BATCH_MAX);
    assert_eq!(batch["minItems"], 1);
    check(
        &doc,
        &MagSample {
            t_us: 5,
            field_ut: [20.0, -1.0, 44.0],
        },
    );
    check(
        &doc,
        &BaroSample {
            t_us: 127,
            pressure_pa: 95_000.5,
            temp_c: Some(21.0),
        },
    );
    for fix in [FixType::NoFix, FixType::Fix3D, FixType::RtkFixed] {
        check(
            &doc,
            &GnssFix {
                t_us: 128,
                utc: Some(UtcTime {
                    year: 2026,
                    month: 12,
                    day: 21,
                    hour: 23,
                    minute: 59,
                    second: 60,
                    nanos: 999_999_999,
                }),
                fix,
                num_sv: 14,
                lat_deg: -33.5,
                lon_deg: 151.25,
                height_ellipsoid_m: 55.0,
                height_msl_m: Some(30.0),
                vel_n_mps: Some(1.0),
                course_deg: Some(359.9),
                hacc_m: Some(0.9),
                pdop: Some(1.4),
                ..Default::default()
            },
        );
    }
    check(&doc, &GnssFix::default());
    for (role, state) in [
        (NodeRole::SensorPublisher, HealthState::Starting),
        (NodeRole::Firmware, HealthState::Failed),
        (NodeRole::MavlinkGateway, HealthState::Ok),
    ] {
        for link in [
            None,
            Some(LinkStats {
                bytes: 1 << 40,
                frames_ok: 77,
                checksum_errors: 1,
                lost_frames: 2,
                resyncs: 3,
                reconnects: 4,
            }),
        ] {
            check(
                &doc,
                &Heartbeat {
                    node: name("sensor-publisher").unwrap(),
                    role,
                    state,
                    uptime_ms: 86_400_000,
                    msgs_in: 1,
                    msgs_out: 2,
                    msgs_rejected: 3,
                    link,
                },
            );
        }
    }
    check(
        &doc,
        &VibrationMetrics {
            t_us: 9,
            accel_rms_mps2: [0.5, 0.6, 0.7],
            gyro_rms_rad_s: [0.01, 0.02, 0.03],
            accel_peak_mps2: 25.0,
            accel_clip_count: 3,
            gyro_clip_count: 0,
        },
    );
}
