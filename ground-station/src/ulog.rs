//! PX4 ULog import into replay records.
//!
//! Parses the ULog container (PX4 "ULog File Format": 16-byte header `ULog\x01\x12\x35`,
//! version, start time; then messages `u16 size, u8 type, body`): flag bits `B`
//! (appended-data offsets), formats `F`, info `I`, multi info `M`, parameters `P`/`Q`,
//! subscriptions `A`, data `D`; other types are skipped. Fields are packed little-endian
//! in format order (padding fields included), nested formats and arrays supported.
//!
//! Topics used (instance 0 of each): `sensor_combined` (`gyro_rad`, `accelerometer_m_s2`
//! at `timestamp`) → `imu`; `vehicle_magnetometer.magnetometer_ga` or `sensor_mag.x/y/z`
//! (gauss ×100 → µT) → `mag`; `vehicle_air_data.baro_pressure_pa` or
//! `sensor_baro.pressure` (Pa; values below 2000 are read as hPa) → `baro`;
//! `vehicle_gps_position`/`sensor_gps` (`lat`/`lon` 1e-7° or `latitude_deg`/`longitude_deg`,
//! `alt_ellipsoid` / `alt` mm or `altitude_*_m`, `vel_*_m_s`, `eph`, `epv`,
//! `s_variance_m_s`, `fix_type`, `satellites_used`) → `gnss`; `vehicle_attitude.q`
//! (→ Euler ZYX) and `vehicle_global_position` (`lat`, `lon`, `alt_ellipsoid`) → `truth`
//! rows, described as "PX4 onboard estimate (not ground truth)" — or, when the log has
//! the simulator's ground truth (`vehicle_attitude_groundtruth`,
//! `vehicle_global_position_groundtruth`, `vehicle_local_position_groundtruth` velocities;
//! PX4 SITL logs them), those instead, described as ground truth ([`TruthSource`]; the
//! estimate's topics are then not imported). The old (2016–2017) `sensor_combined`
//! layout also carries the magnetometer (`magnetometer_ga`,
//! `magnetometer_timestamp_relative`) and barometer (`baro_alt_meter`,
//! `baro_timestamp_relative`): those become `mag` and `baro_alt` rows, one per new
//! sample (a relative time stamp of `0x7fffffff` means no sample), unless the log has a
//! magnetometer or barometer topic of its own. When PX4's estimator resets its own
//! heading by more than [`REFERENCE_YAW_RESET_DEG`] during the log (`vehicle_attitude`
//! `quat_reset_counter` and `delta_q_reset`), the estimate's truth rows carry no yaw from
//! then on ([`UlogImport::reference_yaw_resets`]). When a log has both
//! topics for one sensor (newer PX4 logs `vehicle_gps_position` and `sensor_gps`,
//! `vehicle_magnetometer` and `sensor_mag`, …) only the first named is used, so no
//! sample is imported twice. A data message may omit the trailing `_padding` bytes of
//! its format (PX4 does so; [`import`] accepts the shorter message).
//!
//! A truncated or damaged file yields every record before the damage and an error naming
//! the byte offset.

use std::collections::HashMap;

use common::msg::{BaroSample, ClipFlags, FixType, GnssFix, ImuData, ImuSample, MagSample};
use common::replay::{BaroAlt, ReplayMeta, ReplayRecord, Truth};

/// The ULog magic.
pub const MAGIC: [u8; 7] = [b'U', b'L', b'o', b'g', 0x01, 0x12, 0x35];

/// Errors of ULog parsing.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum UlogError {
    /// Not a ULog file.
    #[error("not a ULog file (bad magic at offset 0)")]
    Magic,
    /// The file ends inside a message or the header.
    #[error("truncated at offset {offset}: {what}")]
    Truncated {
        /// Byte offset of the incomplete item.
        offset: usize,
        /// What was being read.
        what: String,
    },
    /// A malformed definition or data message.
    #[error("malformed message at offset {offset}: {what}")]
    Malformed {
        /// Byte offset of the message.
        offset: usize,
        /// What is wrong.
        what: String,
    },
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Prim {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    I64,
    U64,
    F32,
    F64,
    Bool,
    Char,
}

impl Prim {
    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "int8_t" => Self::I8,
            "uint8_t" => Self::U8,
            "int16_t" => Self::I16,
            "uint16_t" => Self::U16,
            "int32_t" => Self::I32,
            "uint32_t" => Self::U32,
            "int64_t" => Self::I64,
            "uint64_t" => Self::U64,
            "float" => Self::F32,
            "double" => Self::F64,
            "bool" => Self::Bool,
            "char" => Self::Char,
            _ => return None,
        })
    }
    fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 | Self::Bool | Self::Char => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::I64 | Self::U64 | Self::F64 => 8,
        }
    }
    fn read(self, b: &[u8]) -> f64 {
        let a = |n: usize| {
            let mut x = [0u8; 8];
            x[..n].copy_from_slice(&b[..n]);
            x
        };
        match self {
            Self::I8 => b[0] as i8 as f64,
            Self::U8 | Self::Bool | Self::Char => b[0] as f64,
            Self::I16 => i16::from_le_bytes([b[0], b[1]]) as f64,
            Self::U16 => u16::from_le_bytes([b[0], b[1]]) as f64,
            Self::I32 => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Self::U32 => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Self::I64 => i64::from_le_bytes(a(8)) as f64,
            Self::U64 => u64::from_le_bytes(a(8)) as f64,
            Self::F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Self::F64 => f64::from_le_bytes(a(8)),
        }
    }
}

/// A flattened layout: field path (`gyro_rad[0]`, `nested.x`) → (offset, type); and size.
#[derive(Debug, Clone, Default)]
struct Layout {
    fields: HashMap<String, (usize, Prim)>,
    size: usize,
    /// Bytes up to the end of the last field that is not `_padding`: PX4 omits trailing
    /// padding of a top-level message on the wire (pyulog strips it the same way), so a
    /// data message may be this short.
    used: usize,
    timestamp: Option<(usize, Prim)>,
}

impl Layout {
    /// The value of field `name` in data `d` laid out as this format, if it has one.
    fn read(&self, d: &[u8], name: &str) -> Option<f64> {
        self.fields.get(name).map(|(o, p)| p.read(&d[*o..]))
    }
}

/// ZYX Euler angles (roll, pitch, yaw, rad) of a body→NED quaternion `[w, x, y, z]`
/// (Titterton & Weston, 2004, §3.6).
fn quat_euler([w, x, y, z]: [f64; 4]) -> (f64, f64, f64) {
    let roll = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
    let pitch = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin();
    let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
    (roll, pitch, yaw)
}

fn layout_of(
    name: &str,
    formats: &HashMap<String, String>,
    cache: &mut HashMap<String, Layout>,
    depth: usize,
) -> Result<Layout, String> {
    if let Some(l) = cache.get(name) {
        return Ok(l.clone());
    }
    if depth > 8 {
        return Err(format!("format `{name}` nests too deeply"));
    }
    let def = formats
        .get(name)
        .ok_or_else(|| format!("no format for `{name}`"))?;
    let mut l = Layout::default();
    for item in def.split(';').filter(|s| !s.trim().is_empty()) {
        let (ty, fname) = item
            .trim()
            .split_once(' ')
            .ok_or_else(|| format!("bad field `{item}` in `{name}`"))?;
        let (base, count) = match ty.split_once('[') {
            Some((b, rest)) => {
                let n: usize = rest
                    .trim_end_matches(']')
                    .parse()
                    .map_err(|_| format!("bad array size in `{item}`"))?;
                (b, Some(n))
            }
            None => (ty, None),
        };
        let n = count.unwrap_or(1);
        for i in 0..n {
            let path = match count {
                Some(_) => format!("{fname}[{i}]"),
                None => fname.to_string(),
            };
            if let Some(p) = Prim::parse(base) {
                l.size += p.size();
                if !fname.starts_with("_padding") {
                    l.fields.insert(path, (l.size - p.size(), p));
                    l.used = l.size;
                }
            } else {
                let sub = layout_of(base, formats, cache, depth + 1)?;
                for (k, (o, p)) in &sub.fields {
                    l.fields.insert(format!("{path}.{k}"), (l.size + o, *p));
                }
                l.size += sub.size;
                l.used = l.size;
            }
        }
    }
    l.timestamp = l.fields.get("timestamp").copied();
    cache.insert(name.to_string(), l.clone());
    Ok(l)
}

/// Which topics become the `truth` rows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum TruthSource {
    /// The simulator's ground truth when the log has any `vehicle_*_groundtruth` topic,
    /// else PX4's onboard estimate.
    #[default]
    Auto,
    /// Only the simulator's ground truth (no truth rows if the log has none).
    Groundtruth,
    /// Only PX4's onboard estimate (`vehicle_attitude`, `vehicle_global_position`).
    Estimate,
}

impl TruthSource {
    /// Parse `auto`, `groundtruth` or `estimate`.
    pub fn from_name(s: &str) -> Option<Self> {
        match s {
            "auto" => Some(Self::Auto),
            "groundtruth" => Some(Self::Groundtruth),
            "estimate" => Some(Self::Estimate),
            _ => None,
        }
    }
}

/// What the `truth` rows of an import are.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum TruthUsed {
    /// No truth rows.
    #[default]
    None,
    /// The simulator's ground truth topics.
    Groundtruth,
    /// PX4's onboard estimate.
    Estimate,
}

/// Options of [`import_with`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ImportOptions {
    /// Which topics become the `truth` rows.
    pub truth: TruthSource,
}

/// Result of an import.
#[derive(Debug, Clone, Default)]
pub struct UlogImport {
    /// What the `truth` rows are.
    pub truth_used: TruthUsed,
    /// Records sorted by time.
    pub records: Vec<ReplayRecord>,
    /// Meta data for the replay file.
    pub meta: ReplayMeta,
    /// Info messages (`I`), key → value as text where printable.
    pub info: Vec<(String, String)>,
    /// Number of parameters (`P`).
    pub params: usize,
    /// Data messages read per topic.
    pub counts: HashMap<String, usize>,
    /// Topics read but not used because a preferred topic for the same sensor is in the
    /// log (e.g. `sensor_gps` beside `vehicle_gps_position`), so no sample is imported
    /// twice, and the truth topics of the source not chosen ([`TruthSource`]).
    pub superseded: Vec<String>,
    /// Heading resets of PX4's own estimator during the log (`vehicle_attitude`
    /// `quat_reset_counter` changes with a yaw step of `delta_q_reset` above
    /// [`REFERENCE_YAW_RESET_DEG`]): (time µs, yaw step °). From the first such reset on
    /// the estimate's heading is not a reference (the log cannot say whether the heading
    /// before or after the step was right), so its truth rows carry no `yaw_deg`.
    pub reference_yaw_resets: Vec<(u64, f64)>,
}

/// Yaw step of a reset of PX4's estimator above which its heading stops being a
/// reference, degrees (EKF2's own small resets at alignment and on GNSS start are
/// 0.1–1.5°; a magnetometer fault's or the yaw estimator's emergency reset is tens of
/// degrees).
pub const REFERENCE_YAW_RESET_DEG: f64 = 5.0;

/// Tracks `vehicle_attitude.quat_reset_counter` during a parse.
#[derive(Default)]
struct AttitudeResets {
    last: Option<f64>,
    blank_yaw: bool,
}

impl AttitudeResets {
    fn observe(&mut self, l: &Layout, d: &[u8], out: &mut UlogImport) {
        let g = |n: &str| l.read(d, n);
        let Some(c) = g("quat_reset_counter") else {
            return;
        };
        let changed = self.last.is_some_and(|p| p != c);
        self.last = Some(c);
        if !changed {
            return;
        }
        let (Some(w), Some(x), Some(y), Some(z)) = (
            g("delta_q_reset[0]"),
            g("delta_q_reset[1]"),
            g("delta_q_reset[2]"),
            g("delta_q_reset[3]"),
        ) else {
            return;
        };
        let dyaw = quat_euler([w, x, y, z]).2.to_degrees();
        if dyaw.is_finite() && dyaw.abs() > REFERENCE_YAW_RESET_DEG {
            let t = g("timestamp").unwrap_or(0.0) as u64;
            out.reference_yaw_resets.push((t, dyaw));
            self.blank_yaw = true;
        }
    }
}

/// (sensor group, preference: 0 = best) of a topic that becomes records; truth topics
/// are groups 10 (estimate) and 11 (ground truth), chosen by [`TruthSource`].
fn preference(topic: &str) -> (u8, u8) {
    match topic {
        "sensor_combined" => (0, 0),
        "vehicle_magnetometer" => (1, 0),
        "sensor_mag" => (1, 1),
        "vehicle_air_data" => (2, 0),
        "sensor_baro" => (2, 1),
        "vehicle_gps_position" => (3, 0),
        "sensor_gps" => (3, 1),
        "vehicle_attitude" | "vehicle_global_position" => (GROUP_ESTIMATE, 0),
        t if t.ends_with("_groundtruth") => (GROUP_GROUNDTRUTH, 0),
        _ => (5, 0),
    }
}

const GROUP_ESTIMATE: u8 = 10;
const GROUP_GROUNDTRUTH: u8 = 11;
/// Rank of the magnetometer and barometer fields of the old `sensor_combined` in their
/// groups: the last choice.
const OLD_COMBINED_RANK: u8 = 9;

/// Relative time stamp meaning "no sample" (`RELATIVE_TIMESTAMP_INVALID` of PX4's
/// `sensor_combined.msg`).
const RELATIVE_TIMESTAMP_INVALID: f64 = 2_147_483_647.0;

/// Times of the last magnetometer and barometer sample taken from the old
/// `sensor_combined`, so that each is imported once.
#[derive(Default)]
struct OldCombined {
    mag_t: Option<u64>,
    baro_t: Option<u64>,
}

struct Sub {
    topic: String,
    layout: Layout,
}

/// Parse a ULog file with the default options ([`TruthSource::Auto`]). Returns what was
/// read, and the error that stopped reading, if any.
pub fn import(b: &[u8]) -> (UlogImport, Option<UlogError>) {
    import_with(b, &ImportOptions::default())
}

/// Parse a ULog file. Returns what was read, and the error that stopped reading, if any.
pub fn import_with(b: &[u8], opts: &ImportOptions) -> (UlogImport, Option<UlogError>) {
    let mut out = UlogImport::default();
    let mut from: Vec<(u8, u8)> = Vec::new();
    let err = parse(b, &mut out, &mut from);
    let has_gt = from.iter().any(|(g, _)| *g == GROUP_GROUNDTRUTH);
    let has_est = from.iter().any(|(g, _)| *g == GROUP_ESTIMATE);
    out.truth_used = match opts.truth {
        TruthSource::Auto if has_gt => TruthUsed::Groundtruth,
        TruthSource::Auto | TruthSource::Estimate if has_est => TruthUsed::Estimate,
        TruthSource::Groundtruth if has_gt => TruthUsed::Groundtruth,
        _ => TruthUsed::None,
    };
    let truth_group = match out.truth_used {
        TruthUsed::Groundtruth => Some(GROUP_GROUNDTRUTH),
        TruthUsed::Estimate => Some(GROUP_ESTIMATE),
        TruthUsed::None => None,
    };
    // Of the topics carrying the same sensor, keep the preferred one present; of the
    // truth topics, the chosen source.
    let mut best: HashMap<u8, u8> = HashMap::new();
    for (g, r) in &from {
        if *g == GROUP_ESTIMATE || *g == GROUP_GROUNDTRUTH {
            if Some(*g) == truth_group {
                best.insert(*g, 0);
            }
            continue;
        }
        let e = best.entry(*g).or_insert(*r);
        *e = (*e).min(*r);
    }
    let mut superseded: Vec<String> = out
        .counts
        .keys()
        .filter(|t| {
            let (g, r) = preference(t);
            if g == GROUP_ESTIMATE || g == GROUP_GROUNDTRUTH {
                return from.iter().any(|(fg, _)| *fg == g) && Some(g) != truth_group;
            }
            best.get(&g).is_some_and(|b| *b < r)
        })
        .cloned()
        .collect();
    superseded.sort();
    out.superseded = superseded;
    let recs = std::mem::take(&mut out.records);
    out.records = recs
        .into_iter()
        .zip(&from)
        .filter(|(_, (g, r))| best.get(g) == Some(r))
        .map(|(x, _)| x)
        .collect();
    out.records.sort_by_key(|r| r.t_us());
    out.meta.source.push(format!(
        "PX4 ULog import: {}",
        out.info
            .iter()
            .filter(|(k, _)| k.contains("sys_name") || k.contains("ver_hw") || k.contains("ver_sw"))
            .map(|(k, v)| format!("{k}={v}"))
            .collect::<Vec<_>>()
            .join(", ")
    ));
    out.meta.source.push(
        "t_us = PX4 boot clock (ULog timestamps); mag gauss x100 (uT); GNSS h_m ellipsoidal when the log has alt_ellipsoid, else MSL"
            .into(),
    );
    match out.truth_used {
        TruthUsed::Groundtruth => out.meta.truth.push(
            "simulator ground truth (PX4 SITL): vehicle_attitude_groundtruth, vehicle_global_position_groundtruth, vehicle_local_position_groundtruth velocities".into(),
        ),
        TruthUsed::Estimate => out.meta.truth.push(
            "PX4 onboard estimate (not ground truth): vehicle_attitude, vehicle_global_position".into(),
        ),
        TruthUsed::None => {}
    }
    if let (TruthUsed::Estimate, Some((t, d))) = (out.truth_used, out.reference_yaw_resets.first())
    {
        out.meta.truth.push(format!(
            "no yaw from t_us {t} on: PX4's estimator reset its heading by {d:.1} deg there (quat_reset_counter), so the log cannot say which heading was right"
        ));
    }
    (out, err.err())
}

fn parse(b: &[u8], out: &mut UlogImport, from: &mut Vec<(u8, u8)>) -> Result<(), UlogError> {
    if b.len() < 16 {
        if b.len() >= 7 && b[..7] != MAGIC {
            return Err(UlogError::Magic);
        }
        return Err(UlogError::Truncated {
            offset: 0,
            what: "16-byte file header".into(),
        });
    }
    if b[..7] != MAGIC {
        return Err(UlogError::Magic);
    }
    let mut att_resets = AttitudeResets::default();
    let mut pos = 16usize;
    let mut formats: HashMap<String, String> = HashMap::new();
    let mut cache: HashMap<String, Layout> = HashMap::new();
    let mut subs: HashMap<u16, Sub> = HashMap::new();
    let mut appended: Option<usize> = None;
    let mut old = OldCombined::default();
    while pos < b.len() {
        if let Some(off) = appended {
            if pos < off && pos + 3 <= b.len() {
                let size = u16::from_le_bytes([b[pos], b[pos + 1]]) as usize;
                if pos + 3 + size > off {
                    // A message cut by the appended-data boundary: continue at the
                    // appended data (ULog spec, flag bits message).
                    pos = off;
                    continue;
                }
            }
        }
        if pos + 3 > b.len() {
            return Err(UlogError::Truncated {
                offset: pos,
                what: "message header".into(),
            });
        }
        let size = u16::from_le_bytes([b[pos], b[pos + 1]]) as usize;
        let ty = b[pos + 2];
        let start = pos + 3;
        if start + size > b.len() {
            return Err(UlogError::Truncated {
                offset: pos,
                what: format!(
                    "message '{}' of {size} bytes, {} available",
                    ty as char,
                    b.len() - start
                ),
            });
        }
        let body = &b[start..start + size];
        let bad = |what: String| UlogError::Malformed { offset: pos, what };
        match ty {
            // Flag bits: incompat_flags[0] bit 0 = data appended at appended_offsets[0].
            b'B' if body.len() >= 40 && body[8] & 1 != 0 => {
                let off = u64::from_le_bytes(body[16..24].try_into().unwrap_or([0; 8]));
                if off > 0 {
                    appended = Some(off as usize);
                }
            }
            b'F' => {
                let s = String::from_utf8_lossy(body);
                let (name, def) = s
                    .split_once(':')
                    .ok_or_else(|| bad("format without ':'".into()))?;
                formats.insert(name.to_string(), def.to_string());
                cache.clear();
            }
            b'I' | b'P' => {
                let kl = *body.first().ok_or_else(|| bad("empty info".into()))? as usize;
                if body.len() < 1 + kl {
                    return Err(bad("info key longer than the message".into()));
                }
                let key = String::from_utf8_lossy(&body[1..1 + kl]).into_owned();
                let val = &body[1 + kl..];
                if ty == b'P' {
                    out.params += 1;
                } else {
                    let v = if key.starts_with("char[") {
                        String::from_utf8_lossy(val)
                            .trim_end_matches('\0')
                            .to_string()
                    } else {
                        format!("{} bytes", val.len())
                    };
                    out.info.push((key, v));
                }
            }
            b'A' => {
                if body.len() < 3 {
                    return Err(bad("subscription too short".into()));
                }
                let multi = body[0];
                let id = u16::from_le_bytes([body[1], body[2]]);
                let topic = String::from_utf8_lossy(&body[3..]).into_owned();
                if multi == 0 {
                    let layout = layout_of(&topic, &formats, &mut cache, 0).map_err(bad)?;
                    subs.insert(id, Sub { topic, layout });
                }
            }
            b'R' if body.len() >= 2 => {
                subs.remove(&u16::from_le_bytes([body[0], body[1]]));
            }
            b'D' => {
                if body.len() < 2 {
                    return Err(bad("data message too short".into()));
                }
                let id = u16::from_le_bytes([body[0], body[1]]);
                let Some(sub) = subs.get(&id) else {
                    pos = start + size;
                    continue;
                };
                let data = &body[2..];
                if data.len() < sub.layout.used {
                    return Err(bad(format!(
                        "`{}` data of {} bytes, format needs {}",
                        sub.topic,
                        data.len(),
                        sub.layout.used
                    )));
                }
                *out.counts.entry(sub.topic.clone()).or_default() += 1;
                let estimate_att = sub.topic == "vehicle_attitude";
                if estimate_att {
                    att_resets.observe(&sub.layout, data, out);
                }
                if let Some(mut r) = decode(&sub.topic, &sub.layout, data) {
                    if let (ReplayRecord::Truth(t), true) = (&mut r, estimate_att) {
                        if att_resets.blank_yaw {
                            t.yaw_deg = None;
                        }
                    }
                    out.records.push(r);
                    from.push(preference(&sub.topic));
                }
                if sub.topic == "sensor_combined" {
                    for (r, pref) in decode_old_combined(&sub.layout, data, &mut old) {
                        out.records.push(r);
                        from.push(pref);
                    }
                }
            }
            _ => {}
        }
        pos = start + size;
    }
    Ok(())
}

/// The magnetometer and barometer samples of an old-layout `sensor_combined` message
/// that are new since the last one.
fn decode_old_combined(
    l: &Layout,
    d: &[u8],
    st: &mut OldCombined,
) -> Vec<(ReplayRecord, (u8, u8))> {
    let g = |n: &str| l.read(d, n);
    let mut v = Vec::new();
    let Some(t) = g("timestamp") else {
        return v;
    };
    let at = |rel: Option<f64>| -> Option<u64> {
        let r = rel?;
        if r == RELATIVE_TIMESTAMP_INVALID || !r.is_finite() {
            return None;
        }
        let a = t + r;
        (a >= 0.0).then_some(a as u64)
    };
    let mag = match (
        g("magnetometer_ga[0]"),
        g("magnetometer_ga[1]"),
        g("magnetometer_ga[2]"),
    ) {
        (Some(x), Some(y), Some(z)) => Some([x, y, z]),
        _ => None,
    };
    if let (Some(tm), Some(m)) = (at(g("magnetometer_timestamp_relative")), mag) {
        if st.mag_t != Some(tm) && m.iter().all(|x| x.is_finite()) && m != [0.0; 3] {
            st.mag_t = Some(tm);
            v.push((
                ReplayRecord::Mag(MagSample {
                    t_us: tm,
                    field_ut: [m[0] * 100.0, m[1] * 100.0, m[2] * 100.0],
                }),
                (1, OLD_COMBINED_RANK),
            ));
        }
    }
    if let (Some(tb), Some(h)) = (at(g("baro_timestamp_relative")), g("baro_alt_meter")) {
        if st.baro_t != Some(tb) && h.is_finite() {
            st.baro_t = Some(tb);
            v.push((
                ReplayRecord::BaroAlt(BaroAlt { t_us: tb, h_m: h }),
                (2, OLD_COMBINED_RANK),
            ));
        }
    }
    v
}

fn decode(topic: &str, l: &Layout, d: &[u8]) -> Option<ReplayRecord> {
    let g = |n: &str| l.read(d, n);
    let t_us = g("timestamp")? as u64;
    let v3 = |n: &str| {
        Some([
            g(&format!("{n}[0]"))?,
            g(&format!("{n}[1]"))?,
            g(&format!("{n}[2]"))?,
        ])
    };
    let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
    match topic {
        "sensor_combined" => {
            let w = v3("gyro_rad")?;
            let a = v3("accelerometer_m_s2")?;
            finite(&w).then_some(())?;
            finite(&a).then_some(())?;
            Some(ReplayRecord::Imu(ImuSample {
                t_us,
                data: ImuData::Rate {
                    gyro_rad_s: w,
                    accel_mps2: a,
                },
                temp_c: None,
                clip: ClipFlags::default(),
            }))
        }
        "vehicle_magnetometer" | "sensor_mag" => {
            let m = v3("magnetometer_ga").or_else(|| Some([g("x")?, g("y")?, g("z")?]))?;
            finite(&m).then_some(())?;
            Some(ReplayRecord::Mag(MagSample {
                t_us,
                field_ut: [m[0] * 100.0, m[1] * 100.0, m[2] * 100.0],
            }))
        }
        "vehicle_air_data" | "sensor_baro" => {
            let mut p = g("baro_pressure_pa").or_else(|| g("pressure"))?;
            if p < 2000.0 {
                p *= 100.0; // old sensor_baro in hPa (mbar)
            }
            let tc = g("baro_temp_celcius").or_else(|| g("temperature"));
            p.is_finite().then_some(())?;
            Some(ReplayRecord::Baro(BaroSample {
                t_us,
                pressure_pa: p,
                temp_c: tc.filter(|x| x.is_finite()),
            }))
        }
        "vehicle_gps_position" | "sensor_gps" => {
            let lat = g("latitude_deg").or_else(|| g("lat").map(|x| x * 1e-7))?;
            let lon = g("longitude_deg").or_else(|| g("lon").map(|x| x * 1e-7))?;
            let h_ell = g("altitude_ellipsoid_m").or_else(|| g("alt_ellipsoid").map(|x| x * 1e-3));
            let h_msl = g("altitude_msl_m").or_else(|| g("alt").map(|x| x * 1e-3));
            let h = h_ell.filter(|x| *x != 0.0).or(h_msl)?;
            let fix = match g("fix_type").unwrap_or(0.0) as u8 {
                2 => FixType::Fix2D,
                3 => FixType::Fix3D,
                4 => FixType::Dgnss,
                5 => FixType::RtkFloat,
                6 => FixType::RtkFixed,
                _ => FixType::NoFix,
            };
            let f = |x: Option<f64>| x.filter(|v| v.is_finite());
            let vn = f(g("vel_n_m_s"));
            let ve = f(g("vel_e_m_s"));
            let (gs, course) = match (vn, ve) {
                (Some(n), Some(e)) => (
                    Some(n.hypot(e)),
                    Some(e.atan2(n).to_degrees().rem_euclid(360.0)),
                ),
                _ => (None, None),
            };
            finite(&[lat, lon, h]).then_some(())?;
            Some(ReplayRecord::Gnss(GnssFix {
                t_us,
                fix,
                num_sv: g("satellites_used").unwrap_or(0.0) as u8,
                lat_deg: lat,
                lon_deg: lon,
                height_ellipsoid_m: h,
                height_msl_m: f(h_msl),
                vel_n_mps: vn,
                vel_e_mps: ve,
                vel_d_mps: f(g("vel_d_m_s")),
                ground_speed_mps: gs,
                course_deg: course,
                hacc_m: f(g("eph")),
                vacc_m: f(g("epv")),
                sacc_mps: f(g("s_variance_m_s")),
                hdop: f(g("hdop")),
                vdop: f(g("vdop")),
                ..Default::default()
            }))
        }
        "vehicle_attitude" | "vehicle_attitude_groundtruth" => {
            let q = [g("q[0]")?, g("q[1]")?, g("q[2]")?, g("q[3]")?];
            finite(&q).then_some(())?;
            let (roll, pitch, yaw) = quat_euler(q);
            Some(ReplayRecord::Truth(Truth {
                t_us,
                roll_deg: Some(roll.to_degrees()),
                pitch_deg: Some(pitch.to_degrees()),
                yaw_deg: Some(yaw.to_degrees().rem_euclid(360.0)),
                ..Default::default()
            }))
        }
        "vehicle_local_position_groundtruth" => {
            let f = |x: Option<f64>| x.filter(|v| v.is_finite());
            let t = Truth {
                t_us,
                vn: f(g("vx")),
                ve: f(g("vy")),
                vd: f(g("vz")),
                ..Default::default()
            };
            (t.vn.is_some() || t.ve.is_some() || t.vd.is_some()).then_some(ReplayRecord::Truth(t))
        }
        "vehicle_global_position" | "vehicle_global_position_groundtruth" => {
            let f = |x: Option<f64>| x.filter(|v| v.is_finite());
            let t = Truth {
                t_us,
                lat_deg: f(g("lat")),
                lon_deg: f(g("lon")),
                h_m: f(g("alt_ellipsoid")).filter(|x| *x != 0.0),
                vn: f(g("vel_n")),
                ve: f(g("vel_e")),
                vd: f(g("vel_d")),
                ..Default::default()
            };
            Some(ReplayRecord::Truth(t))
        }
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A minimal ULog writer following the format specification.
    struct W(Vec<u8>);
    impl W {
        fn new() -> Self {
            let mut v = MAGIC.to_vec();
            v.push(1);
            v.extend_from_slice(&1_000u64.to_le_bytes());
            W(v)
        }
        fn msg(&mut self, ty: u8, body: &[u8]) {
            self.0.extend_from_slice(&(body.len() as u16).to_le_bytes());
            self.0.push(ty);
            self.0.extend_from_slice(body);
        }
        fn format(&mut self, s: &str) {
            self.msg(b'F', s.as_bytes());
        }
        fn sub(&mut self, id: u16, name: &str) {
            let mut b = vec![0u8];
            b.extend_from_slice(&id.to_le_bytes());
            b.extend_from_slice(name.as_bytes());
            self.msg(b'A', &b);
        }
        fn data(&mut self, id: u16, payload: &[u8]) {
            let mut b = id.to_le_bytes().to_vec();
            b.extend_from_slice(payload);
            self.msg(b'D', &b);
        }
    }
    fn f32s(v: &[f32]) -> Vec<u8> {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    fn sample_log() -> (Vec<u8>, usize) {
        let mut w = W::new();
        let mut info = vec![b"char[5] sys_name".len() as u8];
        info.extend_from_slice(b"char[5] sys_name");
        info.extend_from_slice(b"PX4\0\0");
        w.msg(b'I', &info);
        w.format("sensor_combined:uint64_t timestamp;float[3] gyro_rad;uint32_t gyro_integral_dt;int32_t accelerometer_timestamp_relative;float[3] accelerometer_m_s2;uint8_t[4] _padding0");
        w.format("vehicle_magnetometer:uint64_t timestamp;float[3] magnetometer_ga");
        w.format("vehicle_air_data:uint64_t timestamp;float baro_alt_meter;float baro_temp_celcius;float baro_pressure_pa");
        w.format("vehicle_gps_position:uint64_t timestamp;int32_t lat;int32_t lon;int32_t alt;int32_t alt_ellipsoid;float eph;float epv;float vel_n_m_s;float vel_e_m_s;float vel_d_m_s;uint8_t fix_type;uint8_t satellites_used");
        w.format("vehicle_attitude:uint64_t timestamp;float[4] q");
        w.sub(0, "sensor_combined");
        w.sub(1, "vehicle_magnetometer");
        w.sub(2, "vehicle_air_data");
        w.sub(3, "vehicle_gps_position");
        w.sub(4, "vehicle_attitude");
        let mut n = 0;
        for i in 0..10u64 {
            let t = 2_000_000 + i * 4_000;
            let mut p = t.to_le_bytes().to_vec();
            p.extend(f32s(&[0.01, -0.02, 0.5]));
            p.extend(4000u32.to_le_bytes());
            p.extend(0i32.to_le_bytes());
            p.extend(f32s(&[0.1, 0.2, -9.75]));
            p.extend([0u8; 4]);
            w.data(0, &p);
            n += 1;
            if i == 5 {
                let mut m = t.to_le_bytes().to_vec();
                m.extend(f32s(&[0.2, 0.0, 0.4]));
                w.data(1, &m);
                let mut b = t.to_le_bytes().to_vec();
                b.extend(f32s(&[300.0, 21.5, 97_000.0]));
                w.data(2, &b);
                let mut g = t.to_le_bytes().to_vec();
                for v in [473_977_508i32, 85_456_073, 488_103, 535_000] {
                    g.extend(v.to_le_bytes());
                }
                g.extend(f32s(&[0.8, 1.5, 1.0, -2.0, 0.25]));
                g.extend([3u8, 12]);
                w.data(3, &g);
                let mut a = t.to_le_bytes().to_vec();
                let h = std::f32::consts::FRAC_PI_4; // yaw 90°: q = (cos 45°, 0, 0, sin 45°)
                a.extend(f32s(&[h.cos(), 0.0, 0.0, h.sin()]));
                w.data(4, &a);
                n += 4;
            }
        }
        (w.0, n)
    }

    #[test]
    fn imports_topics_with_units() {
        let (b, n) = sample_log();
        let (imp, err) = import(&b);
        assert!(err.is_none(), "{err:?}");
        assert_eq!(imp.records.len(), n);
        assert!(imp
            .info
            .iter()
            .any(|(k, v)| k.ends_with("sys_name") && v == "PX4"));
        let mut seen = (0, 0, 0, 0, 0);
        for r in &imp.records {
            match r {
                ReplayRecord::Imu(s) => {
                    seen.0 += 1;
                    let (w, a) = s.rate_and_force();
                    assert!((w[2] - 0.5).abs() < 1e-6 && (a[2] + 9.75).abs() < 1e-5);
                }
                ReplayRecord::Mag(m) => {
                    seen.1 += 1;
                    assert!(
                        (m.field_ut[0] - 20.0).abs() < 1e-4 && (m.field_ut[2] - 40.0).abs() < 1e-4
                    );
                }
                ReplayRecord::Baro(p) => {
                    seen.2 += 1;
                    assert_eq!(p.pressure_pa, 97_000.0);
                }
                ReplayRecord::Gnss(g) => {
                    seen.3 += 1;
                    assert!((g.lat_deg - 47.397_750_8).abs() < 1e-9);
                    assert!((g.lon_deg - 8.545_607_3).abs() < 1e-9);
                    assert!((g.height_ellipsoid_m - 535.0).abs() < 1e-9);
                    assert_eq!((g.fix, g.num_sv), (FixType::Fix3D, 12));
                    assert_eq!(g.vel_d_mps, Some(0.25));
                }
                ReplayRecord::Truth(t) => {
                    seen.4 += 1;
                    assert!((t.yaw_deg.unwrap() - 90.0).abs() < 1e-4);
                    assert!(t.roll_deg.unwrap().abs() < 1e-4);
                }
                _ => panic!("unexpected {r:?}"),
            }
        }
        assert_eq!(seen, (10, 1, 1, 1, 1));
        assert!(imp.meta.truth[0].contains("not ground truth"));
        // Sorted by time and writable as replay CSV v1.
        let mut csv = Vec::new();
        let mut wr = common::replay::ReplayWriter::with_meta(&mut csv, &imp.meta).unwrap();
        for r in &imp.records {
            wr.write(r).unwrap();
        }
        wr.finish().unwrap();
        let (back, meta, _) = common::replay::read_all(&csv[..]).unwrap();
        assert_eq!(back.len(), n);
        assert!(meta
            .truth_description()
            .unwrap()
            .contains("not ground truth"));
    }

    /// The 2016 `sensor_combined` layout with magnetometer and barometer fields.
    fn old_layout_log(with_groundtruth: bool) -> Vec<u8> {
        let mut w = W::new();
        w.format("sensor_combined:uint64_t timestamp;float[3] gyro_rad;float gyro_integral_dt;int32_t accelerometer_timestamp_relative;float[3] accelerometer_m_s2;float accelerometer_integral_dt;int32_t magnetometer_timestamp_relative;float[3] magnetometer_ga;int32_t baro_timestamp_relative;float baro_alt_meter;float baro_temp_celcius;");
        w.format("vehicle_attitude:uint64_t timestamp;float[4] q");
        w.format("vehicle_attitude_groundtruth:uint64_t timestamp;float[4] q");
        w.sub(0, "sensor_combined");
        w.sub(1, "vehicle_attitude");
        w.sub(2, "vehicle_attitude_groundtruth");
        for i in 0..8u64 {
            let t = 1_000_000 + i * 4_000;
            let mut p = t.to_le_bytes().to_vec();
            p.extend(f32s(&[0.0, 0.0, 0.1, 0.004]));
            p.extend(0i32.to_le_bytes());
            p.extend(f32s(&[0.0, 0.0, -9.8, 0.004]));
            // A new magnetometer sample every second message from the third on (the
            // others point back to it); no sample before (invalid relative stamp).
            let mag_rel: i32 = if i < 2 {
                i32::MAX
            } else {
                -((i % 2) as i32) * 4000
            };
            p.extend(mag_rel.to_le_bytes());
            p.extend(f32s(&[0.2, 0.01, 0.4]));
            let baro_rel: i32 = if i == 5 { -1000 } else { i32::MAX };
            p.extend(baro_rel.to_le_bytes());
            p.extend(f32s(&[123.5, 20.0]));
            w.data(0, &p);
            let mut a = t.to_le_bytes().to_vec();
            a.extend(f32s(&[1.0, 0.0, 0.0, 0.0]));
            w.data(1, &a);
            if with_groundtruth {
                let h = std::f32::consts::FRAC_PI_4;
                let mut a = t.to_le_bytes().to_vec();
                a.extend(f32s(&[h.cos(), 0.0, 0.0, h.sin()]));
                w.data(2, &a);
            }
        }
        w.0
    }

    #[test]
    fn old_sensor_combined_gives_each_mag_and_baro_sample_once() {
        let (imp, err) = import(&old_layout_log(false));
        assert!(err.is_none(), "{err:?}");
        let mags: Vec<u64> = imp
            .records
            .iter()
            .filter_map(|r| match r {
                ReplayRecord::Mag(m) => {
                    assert!((m.field_ut[0] - 20.0).abs() < 1e-4);
                    assert!((m.field_ut[2] - 40.0).abs() < 1e-4);
                    Some(m.t_us)
                }
                _ => None,
            })
            .collect();
        assert_eq!(mags, [1_008_000, 1_016_000, 1_024_000]);
        let baro: Vec<_> = imp
            .records
            .iter()
            .filter_map(|r| match r {
                ReplayRecord::BaroAlt(b) => Some(*b),
                _ => None,
            })
            .collect();
        assert_eq!(baro.len(), 1);
        assert_eq!(baro[0].t_us, 1_020_000 - 1_000);
        assert!((baro[0].h_m - 123.5).abs() < 1e-4);
        let imu = imp
            .records
            .iter()
            .filter(|r| matches!(r, ReplayRecord::Imu(_)))
            .count();
        assert_eq!(imu, 8);
        assert!(imp.records.windows(2).all(|w| w[0].t_us() <= w[1].t_us()));
        // No ground truth in this log: the estimate is the reference.
        assert_eq!(imp.truth_used, TruthUsed::Estimate);
        assert!(imp.meta.truth[0].contains("not ground truth"));
        let (gt, _) = import_with(
            &old_layout_log(false),
            &ImportOptions {
                truth: TruthSource::Groundtruth,
            },
        );
        assert_eq!(gt.truth_used, TruthUsed::None);
        assert!(!gt
            .records
            .iter()
            .any(|r| matches!(r, ReplayRecord::Truth(_))));
        assert!(gt.meta.truth.is_empty());
    }

    #[test]
    fn ground_truth_topics_replace_the_estimate_when_present() {
        let b = old_layout_log(true);
        let yaws = |imp: &UlogImport| -> Vec<f64> {
            imp.records
                .iter()
                .filter_map(|r| match r {
                    ReplayRecord::Truth(t) => t.yaw_deg,
                    _ => None,
                })
                .collect()
        };
        for truth in [TruthSource::Auto, TruthSource::Groundtruth] {
            let (imp, err) = import_with(&b, &ImportOptions { truth });
            assert!(err.is_none());
            assert_eq!(imp.truth_used, TruthUsed::Groundtruth);
            let y = yaws(&imp);
            assert_eq!(y.len(), 8);
            assert!(y.iter().all(|y| (y - 90.0).abs() < 1e-4), "{y:?}");
            assert!(imp.meta.truth[0].starts_with("simulator ground truth"));
            assert_eq!(imp.superseded, ["vehicle_attitude"]);
        }
        let (imp, _) = import_with(
            &b,
            &ImportOptions {
                truth: TruthSource::Estimate,
            },
        );
        assert_eq!(imp.truth_used, TruthUsed::Estimate);
        let y = yaws(&imp);
        assert_eq!(y.len(), 8);
        assert!(y.iter().all(|y| y.abs() < 1e-4), "{y:?}");
        assert_eq!(imp.superseded, ["vehicle_attitude_groundtruth"]);
    }

    /// PX4's estimator turning its own heading by 120° mid-log (a real fmu-v5 sample
    /// does at 10.6 s, a magnetometer fault) ends its use as a heading reference; its
    /// small resets (alignment, GNSS start: ~1°) do not.
    #[test]
    fn a_large_yaw_reset_of_the_estimate_ends_its_heading_reference() {
        let mut w = W::new();
        w.format("vehicle_attitude:uint64_t timestamp;float[4] q;float[4] delta_q_reset;uint8_t quat_reset_counter;uint8_t[7] _padding0;");
        w.sub(0, "vehicle_attitude");
        let small = 0.5f32.to_radians();
        let big = 60f32.to_radians(); // half of the 120° step
        for i in 0..6u64 {
            let (counter, dq) = match i {
                0 | 1 => (0u8, [1.0, 0.0, 0.0, 0.0]),
                2 | 3 => (1, [small.cos(), 0.0, 0.0, small.sin()]),
                _ => (2, [big.cos(), 0.0, 0.0, big.sin()]),
            };
            let mut a = (1_000_000 + i * 10_000).to_le_bytes().to_vec();
            a.extend(f32s(&[1.0, 0.0, 0.0, 0.0]));
            a.extend(f32s(&dq));
            a.push(counter);
            a.extend([0u8; 7]);
            w.data(0, &a);
        }
        let (imp, err) = import(&w.0);
        assert!(err.is_none(), "{err:?}");
        let yaws: Vec<Option<f64>> = imp
            .records
            .iter()
            .filter_map(|r| match r {
                ReplayRecord::Truth(t) => Some(t.yaw_deg),
                _ => None,
            })
            .collect();
        assert_eq!(yaws.len(), 6);
        assert!(yaws[..4].iter().all(Option::is_some), "{yaws:?}");
        assert!(yaws[4..].iter().all(Option::is_none), "{yaws:?}");
        assert_eq!(imp.reference_yaw_resets.len(), 1);
        let (t, d) = imp.reference_yaw_resets[0];
        assert_eq!(t, 1_040_000);
        assert!((d - 120.0).abs() < 0.01, "{d}");
    }

    #[test]
    fn truncated_file_names_the_offset_and_keeps_earlier_data() {
        let (b, n) = sample_log();
        let cut = b.len() - 10;
        let (imp, err) = import(&b[..cut]);
        let e = err.expect("truncation reported");
        match &e {
            UlogError::Truncated { offset, .. } => assert!(*offset < cut && *offset > 16),
            other => panic!("{other:?}"),
        }
        assert!(e.to_string().starts_with("truncated at offset "));
        assert_eq!(imp.records.len(), n - 1);
        assert!(matches!(
            import(b"ULog").1,
            Some(UlogError::Truncated { offset: 0, .. })
        ));
        assert_eq!(import(b"xxxxxxxxxxxxxxxxxxxx").1, Some(UlogError::Magic));
        // Random damage never panics.
        let mut d = b.clone();
        for i in (20..d.len()).step_by(7) {
            d[i] ^= 0x5a;
        }
        let _ = import(&d);
    }
}
