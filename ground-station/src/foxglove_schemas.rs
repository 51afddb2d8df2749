//! uavnav samples as messages Foxglove decodes natively: the shared translation behind
//! `record` (MCAP, [`crate::mcap_io`]) and `uavnav-ground foxglove` (live WebSocket).
//!
//! Every sample becomes its JSON form on its own key, with the JSON Schema of its type
//! (`uavnav.<Type>`, from the published schema [`common::wire::schema`]); some are also
//! turned into Foxglove's well-known schemas, on derived topics:
//!
//! | from | topic | schema |
//! |---|---|---|
//! | `nav/<id>`, `nav/selected` | `<key>/fix` | `foxglove.LocationFix` (σ of the solution as ENU covariance; heading and ENU velocity while the estimator vouches for them) |
//! | `nav/<id>`, `nav/selected` | `<key>/pose` | `foxglove.PoseInFrame` (frame `enu`) |
//! | `nav/<id>`, `nav/selected` | `<key>/tf` | `foxglove.FrameTransform` `enu` → `<id>` (`selected`) |
//! | `raw/gnss` (2-D fix or better) | `<key>/fix` | `foxglove.LocationFix` (hAcc/vAcc as ENU covariance) |
//! | selector switches, solution status and node health changes | `uavnav/<v>/events` | `foxglove.Log` |
//!
//! Frames: Foxglove (like ROS) uses ENU for the world and FLU for bodies, so the
//! attitude `quat_nb` (body FRD → NED) is published as `q_enu_ned ⊗ q_nb ⊗ q_frd_flu`
//! and positions as ENU metres in a local tangent plane (`enu`) whose origin is the first
//! position seen. Foxglove messages carry the reception time (UNIX) as `timestamp`; the
//! sensor time (`t_us`) is the MCAP publish time of every message derived from a sample
//! that has one.

use std::collections::HashMap;
use std::sync::OnceLock;

use common::geo::LocalNed;
use common::msg::{
    BaroSample, GnssFix, HealthState, Heartbeat, ImuBatch, ImuSample, MagSample, NavState,
    SelectedNav, SolutionStatus, VibrationMetrics,
};
use common::wire::{self, schema, MsgKind, WireError};
use serde_json::{json, Value};

/// Schema encoding of every channel.
pub const SCHEMA_ENCODING: &str = "jsonschema";
/// Message encoding of every channel.
pub const MESSAGE_ENCODING: &str = "json";

/// Prefix of the schema names of uavnav messages (`uavnav.NavState`).
pub const UAVNAV_PREFIX: &str = "uavnav.";
/// Schema name of JSON payloads without a published schema (`status/*`, `sim/truth`).
pub const JSON_OBJECT: &str = "uavnav.JsonObject";

const TIME: &str = r#"{"type":"object","title":"time","properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0,"maximum":999999999}}}"#;

fn vec3() -> Value {
    json!({"type":"object","title":"foxglove.Vector3","properties":{
        "x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"}}})
}
fn quat() -> Value {
    json!({"type":"object","title":"foxglove.Quaternion","properties":{
        "x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"},"w":{"type":"number"}}})
}
fn time() -> Value {
    serde_json::from_str(TIME).unwrap_or(Value::Null)
}

fn well_known(name: &str) -> Option<Value> {
    Some(match name {
        "foxglove.LocationFix" => json!({
            "title": "foxglove.LocationFix",
            "description": "A navigation satellite fix for any Global Navigation Satellite System",
            "type": "object",
            "properties": {
                "timestamp": time(),
                "frame_id": {"type": "string"},
                "latitude": {"type": "number", "description": "Latitude in degrees"},
                "longitude": {"type": "number", "description": "Longitude in degrees"},
                "altitude": {"type": "number", "description": "Altitude in meters"},
                "position_covariance": {"type": "array", "items": {"type": "number"},
                    "minItems": 9, "maxItems": 9,
                    "description": "Position covariance (m^2), ENU, row-major"},
                "position_covariance_type": {"title": "foxglove.PositionCovarianceType",
                    "oneOf": [
                        {"title": "UNKNOWN", "const": 0},
                        {"title": "APPROXIMATED", "const": 1},
                        {"title": "DIAGONAL_KNOWN", "const": 2},
                        {"title": "KNOWN", "const": 3}]},
                "heading": {"type": "number",
                    "description": "Heading (yaw angle), in radians, measured clockwise from north"},
                "velocity": {"title": "foxglove.Vector3", "type": "object",
                    "description": "Velocity in local East-North-Up (ENU) frame in m/s",
                    "properties": {"x": {"type": "number"}, "y": {"type": "number"},
                                   "z": {"type": "number"}}}
            }
        }),
        "foxglove.FrameTransform" => json!({
            "title": "foxglove.FrameTransform",
            "description": "A transform between two reference frames in 3D space",
            "type": "object",
            "properties": {
                "timestamp": time(),
                "parent_frame_id": {"type": "string"},
                "child_frame_id": {"type": "string"},
                "translation": vec3(),
                "rotation": quat()
            }
        }),
        "foxglove.PoseInFrame" => json!({
            "title": "foxglove.PoseInFrame",
            "description": "A timestamped pose for an object or reference frame in 3D space",
            "type": "object",
            "properties": {
                "timestamp": time(),
                "frame_id": {"type": "string"},
                "pose": {"type": "object", "title": "foxglove.Pose",
                    "properties": {"position": vec3(), "orientation": quat()}}
            }
        }),
        "foxglove.Log" => json!({
            "title": "foxglove.Log",
            "description": "A log message",
            "type": "object",
            "properties": {
                "timestamp": time(),
                "level": {"title": "foxglove.LogLevel", "oneOf": [
                    {"title": "UNKNOWN", "const": 0}, {"title": "DEBUG", "const": 1},
                    {"title": "INFO", "const": 2}, {"title": "WARNING", "const": 3},
                    {"title": "ERROR", "const": 4}, {"title": "FATAL", "const": 5}]},
                "message": {"type": "string"},
                "name": {"type": "string"},
                "file": {"type": "string"},
                "line": {"type": "integer", "minimum": 0}
            }
        }),
        JSON_OBJECT => json!({
            "title": JSON_OBJECT,
            "description": "JSON value of a uavnav status or simulator key (no fixed schema)",
            "type": ["object", "array"]
        }),
        _ => return None,
    })
}

/// The JSON Schema text of a channel's schema name (`uavnav.NavState`,
/// `foxglove.LocationFix`, …), `None` for an unknown name.
pub fn schema_text(name: &str) -> Option<&'static str> {
    static ALL: OnceLock<HashMap<String, String>> = OnceLock::new();
    let all = ALL.get_or_init(|| {
        let mut m = HashMap::new();
        for k in MsgKind::ALL {
            if k == MsgKind::Json {
                continue;
            }
            if let Ok(s) = schema::message_schema(k) {
                m.insert(format!("{UAVNAV_PREFIX}{}", k.name()), s.to_string());
            }
        }
        for n in [
            "foxglove.LocationFix",
            "foxglove.FrameTransform",
            "foxglove.PoseInFrame",
            "foxglove.Log",
            JSON_OBJECT,
        ] {
            if let Some(v) = well_known(n) {
                m.insert(n.to_string(), v.to_string());
            }
        }
        m
    });
    all.get(name).map(String::as_str)
}

/// The message kind a `uavnav.<Type>` schema name stands for.
pub fn kind_of_schema(name: &str) -> Option<MsgKind> {
    let t = name.strip_prefix(UAVNAV_PREFIX)?;
    MsgKind::ALL
        .into_iter()
        .find(|k| *k != MsgKind::Json && k.name() == t)
}

/// One message to publish or record.
#[derive(Debug, Clone, PartialEq)]
pub struct Translated {
    /// Channel topic.
    pub topic: String,
    /// Schema name (a key of [`schema_text`]).
    pub schema_name: &'static str,
    /// The JSON message.
    pub json: Vec<u8>,
    /// Envelope sequence number (0 for JSON payloads and derived messages).
    pub sequence: u32,
    /// Sensor time of the sample in ns (`t_us` · 1000) when it has one, else the time the
    /// caller gave as publication time.
    pub publish_time_ns: u64,
    /// True for a message derived from another (well-known schemas, events): readers of
    /// uavnav recordings skip these, the sample itself is on its own key.
    pub derived: bool,
}

/// Why a sample was not translated.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Untranslatable {
    /// An envelope this build cannot decode (another schema version, corrupt body).
    #[error("{0}")]
    Wire(#[from] WireError),
    /// Neither an envelope nor JSON.
    #[error("payload is neither a uavnav envelope nor JSON")]
    Unknown,
}

fn stamp(ns: u64) -> Value {
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

/// Quaternion product `a ⊗ b`, `[w, x, y, z]`.
fn qmul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    [
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ]
}

/// The attitude body FLU → ENU of a `quat_nb` (body FRD → NED), `[w, x, y, z]`.
pub fn quat_enu_flu(q_nb: [f64; 4]) -> [f64; 4] {
    let h = std::f64::consts::FRAC_1_SQRT_2;
    // NED → ENU: swap x and y, negate z (180° about the axis (1, 1, 0)/√2).
    let q_en = [0.0, h, h, 0.0];
    // FLU → FRD: 180° about x.
    let q_bf = [0.0, 1.0, 0.0, 0.0];
    qmul(qmul(q_en, q_nb), q_bf)
}

/// Stateful translation of a stream of samples (the local ENU origin and the last
/// states the events compare with).
#[derive(Default)]
pub struct Translator {
    origin: Option<LocalNed>,
    selected: HashMap<String, (String, u32)>,
    status: HashMap<String, SolutionStatus>,
    health: HashMap<String, HealthState>,
}

fn vehicle_prefix(topic: &str) -> &str {
    // `uavnav/<vehicle>/...` → `uavnav/<vehicle>`
    let mut it = topic.match_indices('/');
    match (it.next(), it.next()) {
        (Some(_), Some((i, _))) => &topic[..i],
        _ => topic,
    }
}

impl Translator {
    /// A translator with no origin yet.
    pub fn new() -> Self {
        Self::default()
    }

    fn json_of<T: wire::Message + serde::Serialize>(
        data: &[u8],
    ) -> Result<(wire::Header, T, Vec<u8>), Untranslatable> {
        let (h, m) = wire::decode::<T>(data)?;
        let j = serde_json::to_vec(&m).map_err(|_| Untranslatable::Unknown)?;
        Ok((h, m, j))
    }

    /// Translate one sample on `topic` received at `log_time_ns` (UNIX ns) whose Zenoh
    /// publication time is `publish_time_ns`: its own JSON message first, then any derived
    /// ones.
    pub fn translate(
        &mut self,
        topic: &str,
        data: &[u8],
        log_time_ns: u64,
        publish_time_ns: u64,
    ) -> Result<Vec<Translated>, Untranslatable> {
        let own = |schema_name: &'static str, json: Vec<u8>, sequence: u32, t_ns: u64| Translated {
            topic: topic.to_string(),
            schema_name,
            json,
            sequence,
            publish_time_ns: t_ns,
            derived: false,
        };
        let header = match wire::read_header(data) {
            Ok(h) => h,
            Err(WireError::Short(_) | WireError::Magic) => {
                let first = data.iter().find(|b| !b.is_ascii_whitespace());
                return if matches!(first, Some(b'{' | b'['))
                    && serde_json::from_slice::<Value>(data).is_ok()
                {
                    Ok(vec![own(JSON_OBJECT, data.to_vec(), 0, publish_time_ns)])
                } else {
                    Err(Untranslatable::Unknown)
                };
            }
            Err(e) => return Err(e.into()),
        };
        let kind = MsgKind::from_u8(header.kind).ok_or(Untranslatable::Unknown)?;
        let sname = |k: MsgKind| -> &'static str {
            match k {
                MsgKind::Imu => "uavnav.ImuSample",
                MsgKind::Mag => "uavnav.MagSample",
                MsgKind::Baro => "uavnav.BaroSample",
                MsgKind::Gnss => "uavnav.GnssFix",
                MsgKind::Nav => "uavnav.NavState",
                MsgKind::SelectedNav => "uavnav.SelectedNav",
                MsgKind::Heartbeat => "uavnav.Heartbeat",
                MsgKind::Vibration => "uavnav.VibrationMetrics",
                MsgKind::Json => JSON_OBJECT,
                MsgKind::ImuBatch => "uavnav.ImuBatch",
            }
        };
        let us = |t_us: u64| t_us.saturating_mul(1000);
        let mut out = Vec::new();
        match kind {
            MsgKind::Imu => {
                let (h, m, j) = Self::json_of::<ImuSample>(data)?;
                out.push(own(sname(kind), j, h.seq, us(m.t_us)));
            }
            MsgKind::ImuBatch => {
                let (h, b, j) = Self::json_of::<ImuBatch>(data)?;
                let newest = b.last().map_or(publish_time_ns, |s| us(s.t_us));
                out.push(own(sname(kind), j, h.seq, newest));
                // Each sample on its own as well (`<topic>/samples`), so that a plot of
                // the IMU reads the same whether the stream was batched or not.
                for s in &b.samples {
                    out.push(self.derived(
                        format!("{topic}/samples"),
                        "uavnav.ImuSample",
                        serde_json::to_value(s).unwrap_or(Value::Null),
                        us(s.t_us),
                    ));
                }
            }
            MsgKind::Mag => {
                let (h, m, j) = Self::json_of::<MagSample>(data)?;
                out.push(own(sname(kind), j, h.seq, us(m.t_us)));
            }
            MsgKind::Baro => {
                let (h, m, j) = Self::json_of::<BaroSample>(data)?;
                out.push(own(sname(kind), j, h.seq, us(m.t_us)));
            }
            MsgKind::Vibration => {
                let (h, m, j) = Self::json_of::<VibrationMetrics>(data)?;
                out.push(own(sname(kind), j, h.seq, us(m.t_us)));
            }
            MsgKind::Gnss => {
                let (h, g, j) = Self::json_of::<GnssFix>(data)?;
                out.push(own(sname(kind), j, h.seq, us(g.t_us)));
                if g.fix >= common::msg::FixType::Fix2D {
                    out.push(self.gnss_fix(topic, &g, log_time_ns));
                }
            }
            MsgKind::Nav => {
                let (h, n, j) = Self::json_of::<NavState>(data)?;
                out.push(own(sname(kind), j, h.seq, us(n.t_us)));
                let id = n.estimator_id.to_string();
                self.nav_derived(topic, &id, &n, log_time_ns, &mut out);
            }
            MsgKind::SelectedNav => {
                let (h, s, j) = Self::json_of::<SelectedNav>(data)?;
                out.push(own(sname(kind), j, h.seq, us(s.nav.t_us)));
                self.nav_derived(topic, "selected", &s.nav, log_time_ns, &mut out);
                let src = s.nav.estimator_id.to_string();
                let prev = self
                    .selected
                    .insert(topic.to_string(), (src.clone(), s.switches));
                if prev.as_ref() != Some(&(src.clone(), s.switches)) {
                    let (level, text) = match prev {
                        None => (2, format!("selected {src} ({:?})", s.reason)),
                        Some((old, _)) => (
                            3,
                            format!(
                                "selector switched {old} → {src} ({:?}{}), {} switches",
                                s.reason,
                                if s.manual { ", manual" } else { "" },
                                s.switches
                            ),
                        ),
                    };
                    out.push(self.log(topic, log_time_ns, level, "selector", text));
                }
            }
            MsgKind::Heartbeat => {
                let (h, hb, j) = Self::json_of::<Heartbeat>(data)?;
                out.push(own(sname(kind), j, h.seq, publish_time_ns));
                self.health_event(topic, &hb, log_time_ns, &mut out);
            }
            MsgKind::Json => return Err(Untranslatable::Unknown),
        }
        Ok(out)
    }

    fn derived(&self, topic: String, schema_name: &'static str, v: Value, t_ns: u64) -> Translated {
        Translated {
            topic,
            schema_name,
            json: serde_json::to_vec(&v).unwrap_or_default(),
            sequence: 0,
            publish_time_ns: t_ns,
            derived: true,
        }
    }

    fn log(&self, topic: &str, log_ns: u64, level: u8, name: &str, message: String) -> Translated {
        self.derived(
            format!("{}/events", vehicle_prefix(topic)),
            "foxglove.Log",
            json!({
                "timestamp": stamp(log_ns),
                "level": level,
                "message": message,
                "name": name,
                "file": topic,
                "line": 0,
            }),
            log_ns,
        )
    }

    fn gnss_fix(&self, topic: &str, g: &GnssFix, log_ns: u64) -> Translated {
        let (cov, kind) = match (g.hacc_m, g.vacc_m) {
            // hAcc is the horizontal 1σ radius: split evenly over east and north.
            (Some(h), Some(v)) => ([h * h / 2.0, h * h / 2.0, v * v], 2),
            (Some(h), None) => ([h * h / 2.0, h * h / 2.0, (2.0 * h) * (2.0 * h)], 1),
            _ => ([0.0; 3], 0),
        };
        self.derived(
            format!("{topic}/fix"),
            "foxglove.LocationFix",
            json!({
                "timestamp": stamp(log_ns),
                "frame_id": "gnss",
                "latitude": g.lat_deg,
                "longitude": g.lon_deg,
                "altitude": g.height_ellipsoid_m,
                "position_covariance": [cov[0], 0.0, 0.0, 0.0, cov[1], 0.0, 0.0, 0.0, cov[2]],
                "position_covariance_type": kind,
            }),
            g.t_us.saturating_mul(1000),
        )
    }

    fn nav_derived(
        &mut self,
        topic: &str,
        frame: &str,
        n: &NavState,
        log_ns: u64,
        out: &mut Vec<Translated>,
    ) {
        let t_ns = n.t_us.saturating_mul(1000);
        let has_pos = n.status >= SolutionStatus::Aligning
            && (n.lat_deg != 0.0 || n.lon_deg != 0.0)
            && n.flags.has(common::msg::NavFlags::POSITION_VALID);
        if has_pos {
            let s = &n.sigma.pos_ned_m;
            let mut fix = json!({
                "timestamp": stamp(log_ns),
                "frame_id": frame,
                "latitude": n.lat_deg,
                "longitude": n.lon_deg,
                "altitude": n.height_m,
                // NED σ → ENU variances.
                "position_covariance": [s[1] * s[1], 0.0, 0.0, 0.0, s[0] * s[0], 0.0, 0.0, 0.0, s[2] * s[2]],
                "position_covariance_type": 2,
            });
            // Heading and velocity only while the estimator vouches for them: an absent
            // field draws no arrow, a zero would draw a wrong one.
            if n.flags.has(common::msg::NavFlags::HEADING_VALID) {
                fix["heading"] = json!(n.yaw_deg.to_radians());
            }
            if n.flags.has(common::msg::NavFlags::VELOCITY_VALID) {
                let v = &n.vel_ned_mps;
                fix["velocity"] = json!({"x": v[1], "y": v[0], "z": -v[2]});
            }
            out.push(self.derived(format!("{topic}/fix"), "foxglove.LocationFix", fix, t_ns));
            if self.origin.is_none() {
                self.origin = Some(LocalNed::new(n.lat_deg, n.lon_deg, n.height_m));
            }
        }
        let ned = match (&self.origin, has_pos) {
            (Some(o), true) => o.to_ned(n.lat_deg, n.lon_deg, n.height_m),
            _ => [0.0; 3],
        };
        let q = quat_enu_flu(n.quat_nb);
        let translation = json!({"x": ned[1], "y": ned[0], "z": -ned[2]});
        let rotation = json!({"x": q[1], "y": q[2], "z": q[3], "w": q[0]});
        out.push(self.derived(
            format!("{topic}/pose"),
            "foxglove.PoseInFrame",
            json!({
                "timestamp": stamp(log_ns),
                "frame_id": "enu",
                "pose": {"position": translation, "orientation": rotation},
            }),
            t_ns,
        ));
        out.push(self.derived(
            format!("{topic}/tf"),
            "foxglove.FrameTransform",
            json!({
                "timestamp": stamp(log_ns),
                "parent_frame_id": "enu",
                "child_frame_id": frame,
                "translation": translation,
                "rotation": rotation,
            }),
            t_ns,
        ));
        let prev = self.status.insert(topic.to_string(), n.status);
        if prev.is_some_and(|p| p != n.status) {
            let level = if n.status < SolutionStatus::Degraded {
                4
            } else if n.status == SolutionStatus::Degraded {
                3
            } else {
                2
            };
            let text = format!(
                "{} ({}) status {:?} → {:?}",
                n.estimator_id,
                n.variant,
                prev.unwrap_or_default(),
                n.status
            );
            out.push(self.log(topic, log_ns, level, n.estimator_id.as_str(), text));
        }
    }

    fn health_event(
        &mut self,
        topic: &str,
        hb: &Heartbeat,
        log_ns: u64,
        out: &mut Vec<Translated>,
    ) {
        let node = hb.node.to_string();
        let prev = self.health.insert(node.clone(), hb.state);
        if prev != Some(hb.state) {
            let level = match hb.state {
                HealthState::Starting | HealthState::Ok => 2,
                HealthState::Degraded => 3,
                HealthState::Failed => 4,
            };
            let text = match prev {
                None => format!("{node} ({:?}) is {:?}", hb.role, hb.state),
                Some(p) => format!("{node} ({:?}) {p:?} → {:?}", hb.role, hb.state),
            };
            out.push(self.log(topic, log_ns, level, &node, text));
        }
    }
}

/// Decode the JSON of a `uavnav.<Type>` message back into its envelope with `sequence`
/// (what a recording of JSON channels is played and converted from).
pub fn envelope_from_json(kind: MsgKind, json: &[u8], sequence: u32) -> Result<Vec<u8>, String> {
    fn enc<T: wire::Message>(json: &[u8], seq: u32) -> Result<Vec<u8>, String> {
        let m: T = serde_json::from_slice(json).map_err(|e| e.to_string())?;
        Ok(wire::encode(&m, seq))
    }
    match kind {
        MsgKind::Imu => enc::<ImuSample>(json, sequence),
        MsgKind::Mag => enc::<MagSample>(json, sequence),
        MsgKind::Baro => enc::<BaroSample>(json, sequence),
        MsgKind::Gnss => enc::<GnssFix>(json, sequence),
        MsgKind::Nav => enc::<NavState>(json, sequence),
        MsgKind::SelectedNav => enc::<SelectedNav>(json, sequence),
        MsgKind::Heartbeat => enc::<Heartbeat>(json, sequence),
        MsgKind::Vibration => enc::<VibrationMetrics>(json, sequence),
        MsgKind::Json => Err("no envelope for JSON".into()),
        MsgKind::ImuBatch => enc::<ImuBatch>(json, sequence),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::geo::quat_rotate;
    use common::msg::{name, NavFlags, SelectReason};

    fn rot(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
        quat_rotate(q, v)
    }

    #[test]
    fn attitude_in_enu_flu() {
        // Level, heading east (yaw 90°): body forward (FLU x) points east (ENU x), body
        // left points north, body up is up.
        let q_nb = common::geo::euler_to_quat(0.0, 0.0, std::f64::consts::FRAC_PI_2);
        let q = quat_enu_flu(q_nb);
        let close = |a: [f64; 3], b: [f64; 3]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-12);
        assert!(close(rot(q, [1.0, 0.0, 0.0]), [1.0, 0.0, 0.0]));
        assert!(close(rot(q, [0.0, 1.0, 0.0]), [0.0, 1.0, 0.0]));
        assert!(close(rot(q, [0.0, 0.0, 1.0]), [0.0, 0.0, 1.0]));
        // Heading north, pitched up 10°: forward points north and up.
        let q = quat_enu_flu(common::geo::euler_to_quat(0.0, 10f64.to_radians(), 0.0));
        let f = rot(q, [1.0, 0.0, 0.0]);
        assert!(f[0].abs() < 1e-12 && f[1] > 0.98 && f[2] > 0.17, "{f:?}");
    }

    #[test]
    fn selected_nav_gives_its_json_a_fix_a_pose_and_a_switch_event() {
        let mut nav = NavState {
            t_us: 5_000_000,
            estimator_id: name("eskf-a").unwrap(),
            variant: name("eskf").unwrap(),
            status: SolutionStatus::Valid,
            flags: NavFlags(NavFlags::POSITION_VALID),
            quat_nb: [1.0, 0.0, 0.0, 0.0],
            lat_deg: 49.2,
            lon_deg: 16.6,
            height_m: 300.0,
            ..Default::default()
        };
        nav.sigma.pos_ned_m = [1.0, 2.0, 3.0];
        let mut s = SelectedNav {
            nav,
            switches: 0,
            reason: SelectReason::Initial,
            manual: false,
        };
        let mut t = Translator::new();
        let topic = "uavnav/ul-01/nav/selected";
        let out = t
            .translate(topic, &wire::encode(&s, 7), 1_000_000_000_123, 9)
            .unwrap();
        let names: Vec<_> = out
            .iter()
            .map(|m| (m.topic.as_str(), m.schema_name))
            .collect();
        assert_eq!(
            names,
            [
                (topic, "uavnav.SelectedNav"),
                ("uavnav/ul-01/nav/selected/fix", "foxglove.LocationFix"),
                ("uavnav/ul-01/nav/selected/pose", "foxglove.PoseInFrame"),
                ("uavnav/ul-01/nav/selected/tf", "foxglove.FrameTransform"),
                ("uavnav/ul-01/events", "foxglove.Log"),
            ]
        );
        assert_eq!(
            (out[0].sequence, out[0].publish_time_ns),
            (7, 5_000_000_000)
        );
        let fix: Value = serde_json::from_slice(&out[1].json).unwrap();
        assert_eq!(fix["latitude"], 49.2);
        assert_eq!(fix["timestamp"], json!({"sec": 1000, "nsec": 123}));
        assert_eq!(fix["position_covariance"][0], 4.0); // σE² = σ_east²
        assert_eq!(fix["position_covariance"][4], 1.0);
        assert_eq!(fix["position_covariance"][8], 9.0);
        // Heading and velocity not vouched for: left out, not zero.
        assert!(
            fix.get("heading").is_none() && fix.get("velocity").is_none(),
            "{fix}"
        );
        // The JSON goes back to the same envelope.
        let back = envelope_from_json(MsgKind::SelectedNav, &out[0].json, 7).unwrap();
        assert_eq!(back, wire::encode(&s, 7));
        // A switch is an event; the same source again is not.
        s.nav.estimator_id = name("thesis-a").unwrap();
        s.switches = 1;
        s.reason = SelectReason::SourceLost;
        let out = t.translate(topic, &wire::encode(&s, 8), 2, 2).unwrap();
        let ev: Value = serde_json::from_slice(&out.last().unwrap().json).unwrap();
        assert!(
            ev["message"]
                .as_str()
                .unwrap()
                .contains("eskf-a → thesis-a"),
            "{ev}"
        );
        assert_eq!(ev["level"], 3);
        let out = t.translate(topic, &wire::encode(&s, 9), 3, 3).unwrap();
        assert!(out.iter().all(|m| m.schema_name != "foxglove.Log"));
    }

    #[test]
    fn an_imu_batch_is_recorded_whole_and_sample_by_sample() {
        let mut b = ImuBatch::default();
        for i in 0..3u64 {
            b.samples
                .push(ImuSample {
                    t_us: 1_000_000 + 2_000 * i,
                    data: common::msg::ImuData::Rate {
                        gyro_rad_s: [0.01 * i as f64, 0.0, 0.0],
                        accel_mps2: [0.0, 0.0, -9.8],
                    },
                    temp_c: None,
                    clip: Default::default(),
                })
                .unwrap();
        }
        let topic = "uavnav/ul-01/raw/imu_batch";
        let out = Translator::new()
            .translate(topic, &wire::encode(&b, 4), 2_000_000_000, 9)
            .unwrap();
        assert_eq!(out.len(), 4);
        assert_eq!(
            (out[0].schema_name, out[0].sequence, out[0].publish_time_ns),
            ("uavnav.ImuBatch", 4, 1_004_000_000)
        );
        let again = envelope_from_json(MsgKind::ImuBatch, &out[0].json, 4).unwrap();
        assert_eq!(again, wire::encode(&b, 4));
        for (i, m) in out[1..].iter().enumerate() {
            assert_eq!(m.topic, "uavnav/ul-01/raw/imu_batch/samples");
            assert_eq!(m.schema_name, "uavnav.ImuSample");
            assert!(m.derived);
            let s: ImuSample = serde_json::from_slice(&m.json).unwrap();
            assert_eq!(s, b.samples[i]);
            assert_eq!(m.publish_time_ns, s.t_us * 1000);
        }
    }

    #[test]
    fn a_vouched_heading_and_velocity_go_into_the_fix_in_foxglove_conventions() {
        let nav = NavState {
            status: SolutionStatus::Valid,
            flags: NavFlags(
                NavFlags::POSITION_VALID | NavFlags::HEADING_VALID | NavFlags::VELOCITY_VALID,
            ),
            quat_nb: [1.0, 0.0, 0.0, 0.0],
            lat_deg: 49.2,
            lon_deg: 16.6,
            yaw_deg: 90.0,
            vel_ned_mps: [1.0, 2.0, -0.5],
            ..Default::default()
        };
        let out = Translator::new()
            .translate("uavnav/ul-01/nav/eskf-a", &wire::encode(&nav, 1), 1, 1)
            .unwrap();
        let fix: Value = serde_json::from_slice(&out[1].json).unwrap();
        // Radians clockwise from north; velocity east, north, up.
        assert!((fix["heading"].as_f64().unwrap() - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert_eq!(fix["velocity"], json!({"x": 2.0, "y": 1.0, "z": 0.5}));
    }

    #[test]
    fn json_payloads_keep_their_bytes_and_foreign_envelopes_are_refused() {
        let mut t = Translator::new();
        let out = t
            .translate("uavnav/ul-01/status/x", br#"{"a":1}"#, 1, 1)
            .unwrap();
        assert_eq!(out[0].schema_name, JSON_OBJECT);
        assert_eq!(out[0].json, br#"{"a":1}"#);
        let mut b = wire::encode(&GnssFix::default(), 1);
        b[2] = 9;
        assert!(matches!(
            t.translate("uavnav/ul-01/raw/gnss", &b, 1, 1),
            Err(Untranslatable::Wire(WireError::Version { .. }))
        ));
        assert_eq!(
            t.translate("k", b"\x01\x02", 1, 1),
            Err(Untranslatable::Unknown)
        );
    }

    #[test]
    fn every_schema_name_has_a_schema() {
        for k in MsgKind::ALL.into_iter().filter(|k| *k != MsgKind::Json) {
            let n = format!("uavnav.{}", k.name());
            let s: Value = serde_json::from_str(schema_text(&n).unwrap()).unwrap();
            assert_eq!(s["title"], k.name());
            assert!(!s.to_string().contains("$ref"), "{n} is not self-contained");
            assert_eq!(kind_of_schema(&n), Some(k));
        }
        for n in [
            "foxglove.LocationFix",
            "foxglove.FrameTransform",
            "foxglove.PoseInFrame",
            "foxglove.Log",
            JSON_OBJECT,
        ] {
            assert!(schema_text(n).is_some(), "{n}");
        }
    }
}
