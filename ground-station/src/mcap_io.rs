//! MCAP recordings of uavnav topics, and their conversion to replay CSV v1.
//!
//! # File layout
//!
//! Written so that Foxglove and the `mcap` libraries decode every channel without uavnav
//! code:
//!
//! - One MCAP **channel per Zenoh key**; the channel topic is the key
//!   (`uavnav/ul-01/raw/imu`), message encoding `json`, schema encoding `jsonschema`.
//! - Each message is the sample's **JSON** form (`serde_json` of the type) with the schema
//!   `uavnav.<Type>` (e.g. `uavnav.NavState`): the self-contained JSON Schema of that type
//!   from the published schema (`schema/uavnav-v<N>.json`, [`common::wire::schema`]).
//!   `status/*` and other JSON keys keep their JSON, with the permissive schema
//!   `uavnav.JsonObject`.
//! - Derived channels with Foxglove's **well-known schemas** (channel metadata
//!   `uavnav_derived=true`): `<nav key>/fix` `foxglove.LocationFix` (σ as covariance),
//!   `<nav key>/pose` `foxglove.PoseInFrame`, `<nav key>/tf` `foxglove.FrameTransform`,
//!   `raw/gnss/fix` `foxglove.LocationFix` (hAcc/vAcc), `uavnav/<v>/events`
//!   `foxglove.Log` (selector switches, solution status and node health changes) — see
//!   [`crate::foxglove_schemas`].
//! - `log_time` is the reception time at the recorder (UNIX ns); `publish_time` the
//!   **sensor time** (`t_us` · 1000) for messages that have one, else the sample's Zenoh
//!   timestamp; `sequence` the envelope's sequence number (0 for JSON).
//! - Metadata records: `uavnav.build` at the start (build, schema version), `uavnav` at
//!   the end (vehicle, build, schema version and file, estimators and their variants,
//!   nodes and roles, the last `status/*` JSON of every node as configuration, message
//!   counts, start and end UTC).
//! - A payload this build cannot decode (another schema version, a corrupt body) is kept
//!   as received on a channel of encoding [`RAW_ENCODING`], never misread.
//! - The file is chunked, uncompressed (no C libraries needed), with the usual summary
//!   and indexes.
//!
//! Older recordings (the envelope as recorded, encoding [`LEGACY_ENCODING`]) are read
//! too: [`read_recording`] gives the samples as they travelled for both layouts, which
//! `mcap-to-replay` and `play` use.
//!
//! [`read_recording`] reads every message up to the first damaged record and returns the
//! error separately: a truncated recording (a recorder that was killed) still yields
//! everything before the damage.

use std::collections::{BTreeMap, BTreeSet, HashMap, HashSet};
use std::io::{Seek, Write};

use common::msg::{BaroSample, GnssFix, ImuSample, MagSample, NavState, SelectedNav};
use common::replay::{ReplayMeta, ReplayRecord, ReplayWriter, Truth};
use common::wire::{self, SCHEMA_VERSION};

use crate::foxglove_schemas::{
    envelope_from_json, kind_of_schema, schema_text, Translated, Translator, JSON_OBJECT,
    MESSAGE_ENCODING, SCHEMA_ENCODING,
};

/// Schema and message encoding of the channels of recordings made before schema
/// version 1 was published as JSON Schema (the envelope as recorded); still read.
pub const LEGACY_ENCODING: &str = "uavnav-postcard";
/// Message encoding of payloads that are neither envelopes this build decodes nor JSON
/// (kept as received: another schema version, a corrupt body).
pub const RAW_ENCODING: &str = "uavnav-raw";
/// Name of the metadata record that describes a recording.
pub const METADATA_NAME: &str = "uavnav";

/// Errors of MCAP recording and conversion.
#[derive(Debug, thiserror::Error)]
pub enum McapIoError {
    /// The mcap library refused an operation or found a damaged record.
    #[error("mcap: {0}")]
    Mcap(#[from] mcap::McapError),
    /// Writing the replay CSV failed.
    #[error("replay: {0}")]
    Replay(#[from] common::replay::ReplayError),
    /// Reading a file failed.
    #[error("I/O: {0}")]
    Io(#[from] std::io::Error),
    /// A message on a `uavnav.<Type>` JSON channel does not decode as that type.
    #[error("{topic}: message {sequence} is not a valid {schema}: {error}")]
    Json {
        /// Channel topic.
        topic: String,
        /// Schema name.
        schema: String,
        /// Message sequence number.
        sequence: u32,
        /// The decoder's error.
        error: String,
    },
}

/// One recorded sample.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Recorded {
    /// Zenoh key.
    pub topic: String,
    /// Reception time, ns since the UNIX epoch.
    pub log_time_ns: u64,
    /// Publication time, ns: the sample's sensor time (`t_us` · 1000, sensor clock) for
    /// messages that have one, else its Zenoh timestamp (UNIX ns) or its reception time.
    pub publish_time_ns: u64,
    /// MCAP message sequence number (the envelope's sequence number; 0 for JSON).
    pub sequence: u32,
    /// The payload as it travelled: the wire envelope (rebuilt from the JSON message of a
    /// current recording) or the JSON of `status/*` keys.
    pub data: Vec<u8>,
}

/// Default chunk size of a recording, bytes.
pub const DEFAULT_CHUNK_BYTES: u64 = 64 * 1024;

/// What a recording saw, for its metadata record.
#[derive(Default)]
struct Seen {
    vehicles: BTreeSet<String>,
    estimators: BTreeMap<String, String>,
    nodes: BTreeMap<String, String>,
    status: BTreeMap<String, serde_json::Value>,
    described: HashSet<String>,
    first_ns: Option<u64>,
    last_ns: u64,
    refused: u64,
}

/// Writes samples to an MCAP file that Foxglove and the `mcap` libraries decode without
/// uavnav code: every sample as JSON with the JSON Schema of its type, Foxglove's
/// well-known schemas on derived topics ([`crate::foxglove_schemas`]), and a metadata
/// record `uavnav` (vehicle, build, schema version, configuration seen).
pub struct Recorder<W: Write + Seek> {
    w: mcap::Writer<W>,
    channels: HashMap<(String, &'static str), u16>,
    schemas: HashMap<&'static str, u16>,
    translator: Translator,
    seen: Seen,
    extra_meta: BTreeMap<String, String>,
    /// Messages written.
    pub messages: u64,
}

fn build_info() -> String {
    format!(
        "uavnav-ground {} ({} {}, {})",
        env!("CARGO_PKG_VERSION"),
        std::env::consts::ARCH,
        std::env::consts::OS,
        if cfg!(debug_assertions) {
            "debug build"
        } else {
            "release build"
        }
    )
}

fn utc_of_ns(ns: u64) -> String {
    let u = common::msg::UtcTime::from_unix_us((ns / 1000) as i64);
    format!(
        "{:04}-{:02}-{:02}T{:02}:{:02}:{:02}.{:03}Z",
        u.year,
        u.month,
        u.day,
        u.hour,
        u.minute,
        u.second,
        u.nanos / 1_000_000
    )
}

fn to_json<T: serde::Serialize>(v: &T) -> String {
    serde_json::to_string(v).unwrap_or_default()
}

impl<W: Write + Seek> Recorder<W> {
    /// Start a recording with chunks of [`DEFAULT_CHUNK_BYTES`].
    pub fn new(out: W) -> Result<Self, McapIoError> {
        Self::with_chunk_size(out, DEFAULT_CHUNK_BYTES)
    }

    /// Start a recording with chunks of about `chunk_bytes` (a killed recorder loses at
    /// most the chunk being written).
    pub fn with_chunk_size(out: W, chunk_bytes: u64) -> Result<Self, McapIoError> {
        let mut w = mcap::WriteOptions::new()
            .compression(None)
            .chunk_size(Some(chunk_bytes))
            .profile("")
            .library(concat!("uavnav-ground ", env!("CARGO_PKG_VERSION")))
            .create(out)?;
        // A first, short record, so that even a recording whose recorder was killed says
        // which build and schema wrote it.
        w.write_metadata(&mcap::records::Metadata {
            name: format!("{METADATA_NAME}.build"),
            metadata: BTreeMap::from([
                ("build".to_string(), build_info()),
                ("schema_version".to_string(), SCHEMA_VERSION.to_string()),
                ("schema".to_string(), wire::schema::file_name()),
            ]),
        })?;
        Ok(Self {
            w,
            channels: HashMap::new(),
            schemas: HashMap::new(),
            translator: Translator::new(),
            seen: Seen::default(),
            extra_meta: BTreeMap::new(),
            messages: 0,
        })
    }

    /// Add an entry to the `uavnav` metadata record written by [`Recorder::finish`] (e.g.
    /// the key expression recorded).
    pub fn set_metadata(&mut self, key: &str, value: &str) {
        self.extra_meta.insert(key.to_string(), value.to_string());
    }

    fn schema_id(&mut self, name: &'static str) -> Result<u16, McapIoError> {
        if let Some(id) = self.schemas.get(name) {
            return Ok(*id);
        }
        let text = schema_text(name).unwrap_or("{}");
        let id = self.w.add_schema(name, SCHEMA_ENCODING, text.as_bytes())?;
        self.schemas.insert(name, id);
        Ok(id)
    }

    fn channel(
        &mut self,
        topic: &str,
        schema_name: &'static str,
        encoding: &'static str,
        derived: bool,
    ) -> Result<u16, McapIoError> {
        let key = (topic.to_string(), schema_name);
        if let Some(c) = self.channels.get(&key) {
            return Ok(*c);
        }
        let schema = if encoding == MESSAGE_ENCODING {
            self.schema_id(schema_name)?
        } else {
            0
        };
        let mut meta = BTreeMap::new();
        meta.insert("zenoh_key".to_string(), topic.to_string());
        if derived {
            meta.insert("uavnav_derived".to_string(), "true".to_string());
        } else if let Some(k) = kind_of_schema(schema_name) {
            meta.insert("zenoh_encoding".to_string(), wire::postcard_encoding(k));
        }
        let c = self.w.add_channel(schema, topic, encoding, &meta)?;
        self.channels.insert(key, c);
        Ok(c)
    }

    fn note(&mut self, topic: &str, t: &Translated) {
        if let Some(v) = topic
            .strip_prefix("uavnav/")
            .and_then(|r| r.split('/').next())
        {
            if !self.seen.vehicles.contains(v) {
                self.seen.vehicles.insert(v.to_string());
            }
        }
        if t.schema_name == JSON_OBJECT {
            if let Ok(v) = serde_json::from_slice(&t.json) {
                self.seen.status.insert(topic.to_string(), v);
            }
            return;
        }
        if self.seen.described.contains(topic) {
            return;
        }
        let v: serde_json::Value = serde_json::from_slice(&t.json).unwrap_or_default();
        let text = |x: &serde_json::Value| x.as_str().unwrap_or_default().to_string();
        match t.schema_name {
            "uavnav.NavState" => {
                self.seen
                    .estimators
                    .insert(text(&v["estimator_id"]), text(&v["variant"]));
            }
            "uavnav.Heartbeat" => {
                self.seen.nodes.insert(text(&v["node"]), text(&v["role"]));
            }
            _ => {}
        }
        self.seen.described.insert(topic.to_string());
    }

    /// Record one sample received at `log_time_ns` whose Zenoh publication time is
    /// `publish_time_ns` (both UNIX ns).
    pub fn record(
        &mut self,
        topic: &str,
        data: &[u8],
        log_time_ns: u64,
        publish_time_ns: u64,
    ) -> Result<(), McapIoError> {
        self.seen.first_ns.get_or_insert(log_time_ns);
        self.seen.last_ns = self.seen.last_ns.max(log_time_ns);
        match self
            .translator
            .translate(topic, data, log_time_ns, publish_time_ns)
        {
            Ok(out) => {
                for t in &out {
                    if !t.derived {
                        self.note(topic, t);
                    }
                    let ch = self.channel(&t.topic, t.schema_name, MESSAGE_ENCODING, t.derived)?;
                    self.w.write_to_known_channel(
                        &mcap::records::MessageHeader {
                            channel_id: ch,
                            sequence: t.sequence,
                            log_time: log_time_ns,
                            publish_time: t.publish_time_ns,
                        },
                        &t.json,
                    )?;
                }
            }
            Err(_) => {
                // Kept as received, never misread: another schema version, a corrupt body.
                self.seen.refused += 1;
                // The envelope's sequence number sits at the same place in every schema
                // version, so a foreign envelope keeps it (read_header refuses them).
                let seq = match data.get(..wire::HEADER_LEN) {
                    Some(h) if h[0..2] == wire::MAGIC => {
                        u32::from_le_bytes([h[8], h[9], h[10], h[11]])
                    }
                    _ => 0,
                };
                let ch = self.channel(topic, "", RAW_ENCODING, false)?;
                self.w.write_to_known_channel(
                    &mcap::records::MessageHeader {
                        channel_id: ch,
                        sequence: seq,
                        log_time: log_time_ns,
                        publish_time: publish_time_ns,
                    },
                    data,
                )?;
            }
        }
        self.messages += 1;
        Ok(())
    }

    /// Write the `uavnav` metadata record, the summary and the indexes, and return the
    /// output.
    pub fn finish(mut self) -> Result<W, McapIoError> {
        let s = &self.seen;
        let mut m = BTreeMap::from([
            (
                "vehicle".to_string(),
                s.vehicles.iter().cloned().collect::<Vec<_>>().join(","),
            ),
            ("build".to_string(), build_info()),
            ("schema_version".to_string(), SCHEMA_VERSION.to_string()),
            ("schema".to_string(), wire::schema::file_name()),
            ("estimators".to_string(), to_json(&s.estimators)),
            ("nodes".to_string(), to_json(&s.nodes)),
            ("configuration".to_string(), to_json(&s.status)),
            ("messages".to_string(), self.messages.to_string()),
            ("refused_payloads".to_string(), s.refused.to_string()),
        ]);
        if let Some(t0) = s.first_ns {
            m.insert("start_utc".to_string(), utc_of_ns(t0));
            m.insert("end_utc".to_string(), utc_of_ns(s.last_ns));
        }
        m.extend(self.extra_meta.clone());
        self.w.write_metadata(&mcap::records::Metadata {
            name: METADATA_NAME.to_string(),
            metadata: m,
        })?;
        self.w.finish()?;
        Ok(self.w.into_inner())
    }
}

/// Read every message of a recording, in file order, as the samples that travelled:
/// messages of `uavnav.<Type>` JSON channels are turned back into their envelopes
/// (sequence number from the MCAP message), derived channels (Foxglove's well-known
/// schemas, events) are skipped, and recordings of the older layout (envelopes as
/// recorded, encoding [`LEGACY_ENCODING`]) are read as they are. Returns the messages read
/// before the first damaged record, and that record's error.
pub fn read_recording(bytes: &[u8]) -> (Vec<Recorded>, Option<McapIoError>) {
    let mut out = Vec::new();
    let stream = match mcap::MessageStream::new(bytes) {
        Ok(s) => s,
        Err(e) => return (out, Some(e.into())),
    };
    for m in stream {
        let m = match m {
            Ok(m) => m,
            Err(e) => return (out, Some(e.into())),
        };
        let ch = &m.channel;
        let schema = ch.schema.as_ref().map(|s| s.name.as_str()).unwrap_or("");
        let data = if ch.message_encoding == MESSAGE_ENCODING {
            if ch
                .metadata
                .get("uavnav_derived")
                .is_some_and(|v| v == "true")
                || schema.starts_with("foxglove.")
            {
                continue;
            }
            match kind_of_schema(schema) {
                Some(k) => match envelope_from_json(k, &m.data, m.sequence) {
                    Ok(d) => d,
                    Err(error) => {
                        let e = McapIoError::Json {
                            topic: ch.topic.clone(),
                            schema: schema.to_string(),
                            sequence: m.sequence,
                            error,
                        };
                        return (out, Some(e));
                    }
                },
                None => m.data.into_owned(),
            }
        } else {
            m.data.into_owned()
        };
        out.push(Recorded {
            topic: ch.topic.clone(),
            log_time_ns: m.log_time,
            publish_time_ns: m.publish_time,
            sequence: m.sequence,
            data,
        });
    }
    (out, None)
}

/// Counts of a conversion to replay CSV.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ConvertStats {
    /// Records written.
    pub written: usize,
    /// Samples on raw keys that did not decode (counted, skipped).
    pub undecodable: usize,
    /// Samples on other keys (nav, health, status…), not part of a replay stream.
    pub other_topics: usize,
}

/// Convert recorded samples into replay records sorted by sensor time (stable for equal
/// times, so the order of reception is kept): `raw/imu`, `raw/mag`, `raw/baro`,
/// `raw/gnss` become sensor records; if `reference_topic` is given, the `NavState` or
/// `SelectedNav` samples on it become `truth` rows.
pub fn to_records(
    msgs: &[Recorded],
    reference_topic: Option<&str>,
) -> (Vec<ReplayRecord>, ConvertStats) {
    let mut st = ConvertStats::default();
    let mut recs = Vec::new();
    for m in msgs {
        let last = m.topic.rsplit('/').next().unwrap_or("");
        let is_raw = m.topic.contains("/raw/");
        let rec = if Some(m.topic.as_str()) == reference_topic {
            let nav = wire::decode::<NavState>(&m.data)
                .map(|x| x.1)
                .or_else(|_| wire::decode::<SelectedNav>(&m.data).map(|x| x.1.nav));
            match nav {
                Ok(n) => Some(ReplayRecord::Truth(Truth {
                    t_us: n.t_us,
                    lat_deg: Some(n.lat_deg),
                    lon_deg: Some(n.lon_deg),
                    h_m: Some(n.height_m),
                    vn: Some(n.vel_ned_mps[0]),
                    ve: Some(n.vel_ned_mps[1]),
                    vd: Some(n.vel_ned_mps[2]),
                    roll_deg: Some(n.roll_deg),
                    pitch_deg: Some(n.pitch_deg),
                    yaw_deg: Some(n.yaw_deg),
                })),
                Err(_) => {
                    st.undecodable += 1;
                    continue;
                }
            }
        } else if is_raw && matches!(last, "imu" | "mag" | "baro" | "gnss") {
            let r = match last {
                "imu" => wire::decode::<ImuSample>(&m.data).map(|x| ReplayRecord::Imu(x.1)),
                "mag" => wire::decode::<MagSample>(&m.data).map(|x| ReplayRecord::Mag(x.1)),
                "baro" => wire::decode::<BaroSample>(&m.data).map(|x| ReplayRecord::Baro(x.1)),
                _ => wire::decode::<GnssFix>(&m.data).map(|x| ReplayRecord::Gnss(x.1)),
            };
            match r {
                Ok(r) => Some(r),
                Err(_) => {
                    st.undecodable += 1;
                    continue;
                }
            }
        } else {
            None
        };
        match rec {
            Some(r) => recs.push(r),
            None => st.other_topics += 1,
        }
    }
    recs.sort_by_key(|r| r.t_us());
    (recs, st)
}

/// The `raw/vibration` samples of a recording, in recorded order; undecodable ones are
/// counted in the second value.
pub fn vibration(msgs: &[Recorded]) -> (Vec<common::msg::VibrationMetrics>, usize) {
    let mut out = Vec::new();
    let mut bad = 0;
    for m in msgs.iter().filter(|m| m.topic.ends_with("/raw/vibration")) {
        match wire::decode::<common::msg::VibrationMetrics>(&m.data) {
            Ok((_, v)) => out.push(v),
            Err(_) => bad += 1,
        }
    }
    (out, bad)
}

/// Write replay CSV v1 from recorded samples (see [`to_records`]). Records the writer
/// refuses (non-finite values) are counted as undecodable.
pub fn write_replay<W: Write>(
    msgs: &[Recorded],
    reference_topic: Option<&str>,
    source: &str,
    out: W,
) -> Result<ConvertStats, McapIoError> {
    let (recs, mut st) = to_records(msgs, reference_topic);
    let mut meta = ReplayMeta {
        source: vec![format!("uavnav MCAP recording {source}")],
        ..Default::default()
    };
    if let Some(t) = reference_topic {
        meta.truth = vec![format!(
            "uavnav estimate recorded on {t} (not ground truth)"
        )];
    }
    let mut w = ReplayWriter::with_meta(out, &meta)?;
    for r in &recs {
        match w.write(r) {
            Ok(()) => st.written += 1,
            Err(common::replay::ReplayError::Field { .. }) => st.undecodable += 1,
            Err(e) => return Err(e.into()),
        }
    }
    w.finish()?;
    Ok(st)
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::msg::{ClipFlags, FixType, ImuData};
    use std::io::Cursor;

    fn imu(t: u64) -> ImuSample {
        ImuSample {
            t_us: t,
            data: ImuData::Rate {
                gyro_rad_s: [0.01 * t as f64 / 1e6, -0.002, 0.003],
                accel_mps2: [0.1, -0.2, -9.81],
            },
            temp_c: None,
            clip: ClipFlags::default(),
        }
    }

    fn sample_recording() -> (Vec<u8>, Vec<ReplayRecord>) {
        let mut rec = Recorder::new(Cursor::new(Vec::new())).unwrap();
        let mut expected = Vec::new();
        for i in 0..200u64 {
            let t = 1_000_000 + i * 5_000;
            let m = imu(t);
            rec.record(
                "uavnav/ul-01/raw/imu",
                &wire::encode(&m, i as u32),
                1_700_000_000_000_000_000 + t * 1000,
                1_700_000_000_000_000_000 + t * 1000 - 300_000,
            )
            .unwrap();
            expected.push(ReplayRecord::Imu(m));
            if i % 20 == 0 {
                let g = GnssFix {
                    t_us: t,
                    fix: FixType::Fix3D,
                    num_sv: 9,
                    lat_deg: 50.1,
                    lon_deg: 14.2,
                    height_ellipsoid_m: 300.5,
                    vel_n_mps: Some(1.0),
                    vel_e_mps: Some(2.0),
                    vel_d_mps: Some(0.0),
                    hacc_m: Some(1.5),
                    ..Default::default()
                };
                rec.record("uavnav/ul-01/raw/gnss", &wire::encode(&g, i as u32), 1, 1)
                    .unwrap();
                expected.push(ReplayRecord::Gnss(g));
            }
        }
        rec.record(
            "uavnav/ul-01/status/sensor-publisher",
            br#"{"frames":3}"#,
            2,
            2,
        )
        .unwrap();
        (rec.finish().unwrap().into_inner(), expected)
    }

    #[test]
    fn mcap_reader_sees_json_channels_schemas_times_and_metadata() {
        let (bytes, _) = sample_recording();
        let summary = mcap::Summary::read(&bytes).unwrap().expect("summary");
        let mut topics: Vec<_> = summary.channels.values().map(|c| c.topic.clone()).collect();
        topics.sort();
        assert_eq!(
            topics,
            [
                "uavnav/ul-01/raw/gnss",
                "uavnav/ul-01/raw/gnss/fix",
                "uavnav/ul-01/raw/imu",
                "uavnav/ul-01/status/sensor-publisher"
            ]
        );
        let ch = |t: &str| {
            summary
                .channels
                .values()
                .find(|c| c.topic == t)
                .unwrap()
                .clone()
        };
        let imu_ch = ch("uavnav/ul-01/raw/imu");
        assert_eq!(imu_ch.message_encoding, "json");
        let s = imu_ch.schema.as_ref().unwrap();
        assert_eq!(
            (s.name.as_str(), s.encoding.as_str()),
            ("uavnav.ImuSample", "jsonschema")
        );
        let schema: serde_json::Value = serde_json::from_slice(&s.data).unwrap();
        assert_eq!(schema["title"], "ImuSample");
        assert_eq!(
            imu_ch.metadata.get("zenoh_encoding").map(String::as_str),
            Some("application/x-uavnav-postcard;kind=ImuSample;v=1")
        );
        let fix = ch("uavnav/ul-01/raw/gnss/fix");
        assert_eq!(fix.schema.as_ref().unwrap().name, "foxglove.LocationFix");
        let st = ch("uavnav/ul-01/status/sensor-publisher");
        assert_eq!(st.message_encoding, "json");
        assert_eq!(st.schema.as_ref().unwrap().name, JSON_OBJECT);
        let stats = summary.stats.unwrap();
        assert_eq!(stats.message_count, 221);
        let msgs: Vec<_> = mcap::MessageStream::new(&bytes)
            .unwrap()
            .collect::<Result<_, _>>()
            .unwrap();
        let first = &msgs[0];
        // Sensor time as publication time.
        assert_eq!(first.publish_time, 1_000_000 * 1000);
        assert_eq!(first.sequence, 0);
        let j: serde_json::Value = serde_json::from_slice(&first.data).unwrap();
        assert_eq!(j["t_us"], 1_000_000);
        assert_eq!(j["data"]["Rate"]["accel_mps2"][2], -9.81);
        // The metadata records.
        let meta: Vec<_> = summary
            .metadata_indexes
            .iter()
            .map(|i| i.name.clone())
            .collect();
        assert_eq!(meta, ["uavnav.build", "uavnav"]);
        let idx = summary.metadata_indexes.last().unwrap();
        let rec = mcap::read::metadata(&bytes, idx).unwrap();
        assert_eq!(rec.metadata["vehicle"], "ul-01");
        assert_eq!(rec.metadata["schema_version"], "1");
        assert_eq!(rec.metadata["schema"], "uavnav-v1.json");
        assert!(rec.metadata["build"].starts_with("uavnav-ground "));
        let conf: serde_json::Value = serde_json::from_str(&rec.metadata["configuration"]).unwrap();
        assert_eq!(conf["uavnav/ul-01/status/sensor-publisher"]["frames"], 3);
        // Read back as the envelopes that travelled.
        let (rec, err) = read_recording(&bytes);
        assert!(err.is_none());
        assert_eq!(rec.len(), 211);
        let (h, m) = wire::decode::<ImuSample>(&rec[0].data).unwrap();
        assert_eq!((h.seq, m), (0, imu(1_000_000)));
    }

    /// A recording of the older layout (envelopes as recorded, encoding
    /// `uavnav-postcard`), as the previous `record` wrote it.
    fn legacy_recording() -> (Vec<u8>, Vec<Vec<u8>>) {
        let mut w = mcap::WriteOptions::new()
            .compression(None)
            .profile("")
            .create(Cursor::new(Vec::new()))
            .unwrap();
        let sch = w
            .add_schema("uavnav.ImuSample", LEGACY_ENCODING, b"uavnav wire envelope")
            .unwrap();
        let meta = BTreeMap::from([("zenoh_key".to_string(), "uavnav/ul-01/raw/imu".to_string())]);
        let ch = w
            .add_channel(sch, "uavnav/ul-01/raw/imu", LEGACY_ENCODING, &meta)
            .unwrap();
        let st = w
            .add_channel(0, "uavnav/ul-01/status/p", "json", &meta)
            .unwrap();
        let mut payloads = Vec::new();
        for i in 0..20u64 {
            let b = wire::encode(&imu(1_000_000 + i * 5000), i as u32);
            w.write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: ch,
                    sequence: i as u32,
                    log_time: 10 + i,
                    publish_time: 10 + i,
                },
                &b,
            )
            .unwrap();
            payloads.push(b);
        }
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: st,
                sequence: 0,
                log_time: 40,
                publish_time: 40,
            },
            br#"{"x":1}"#,
        )
        .unwrap();
        payloads.push(br#"{"x":1}"#.to_vec());
        w.finish().unwrap();
        (w.into_inner().into_inner(), payloads)
    }

    #[test]
    fn legacy_recordings_read_as_they_were_recorded() {
        let (bytes, payloads) = legacy_recording();
        let (msgs, err) = read_recording(&bytes);
        assert!(err.is_none());
        let got: Vec<_> = msgs.iter().map(|m| m.data.clone()).collect();
        assert_eq!(got, payloads);
        let (recs, st) = to_records(&msgs, None);
        assert_eq!((recs.len(), st.undecodable, st.other_topics), (20, 0, 1));
    }

    #[test]
    fn foreign_envelopes_are_kept_raw_and_bad_json_is_reported() {
        let mut rec = Recorder::new(Cursor::new(Vec::new())).unwrap();
        let mut b = wire::encode(&imu(5), 3);
        b[2] = 7; // schema version 7
        rec.record("uavnav/ul-01/raw/imu", &b, 1, 1).unwrap();
        let bytes = rec.finish().unwrap().into_inner();
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        let c = summary.channels.values().next().unwrap();
        assert_eq!(c.message_encoding, RAW_ENCODING);
        let (msgs, err) = read_recording(&bytes);
        assert!(err.is_none());
        assert_eq!(msgs[0].data, b);
        assert_eq!(msgs[0].sequence, 3);
        // A JSON message that is not its schema's type stops the reading with the reason.
        let mut w = mcap::WriteOptions::new()
            .create(Cursor::new(Vec::new()))
            .unwrap();
        let sch = w
            .add_schema("uavnav.ImuSample", "jsonschema", b"{}")
            .unwrap();
        let ch = w
            .add_channel(sch, "uavnav/ul-01/raw/imu", "json", &BTreeMap::new())
            .unwrap();
        let hdr = mcap::records::MessageHeader {
            channel_id: ch,
            sequence: 4,
            log_time: 1,
            publish_time: 1,
        };
        w.write_to_known_channel(&hdr, br#"{"t_us": "soon"}"#)
            .unwrap();
        w.finish().unwrap();
        let bytes = w.into_inner().into_inner();
        let (msgs, err) = read_recording(&bytes);
        assert!(msgs.is_empty());
        let e = err.unwrap().to_string();
        assert!(e.contains("not a valid uavnav.ImuSample"), "{e}");
    }

    #[test]
    fn convert_to_replay_equals_published_messages() {
        let (bytes, expected) = sample_recording();
        let (msgs, err) = read_recording(&bytes);
        assert!(err.is_none());
        let mut csv = Vec::new();
        let st = write_replay(&msgs, None, "test.mcap", &mut csv).unwrap();
        assert_eq!(st.written, expected.len());
        assert_eq!(st.other_topics, 1);
        let (back, _, _) = common::replay::read_all(&csv[..]).unwrap();
        // GNSS round trip: derived ground speed / course are filled in by the reader.
        assert_eq!(back.len(), expected.len());
        for (a, b) in back.iter().zip(&expected) {
            match (a, b) {
                (ReplayRecord::Gnss(x), ReplayRecord::Gnss(y)) => {
                    assert_eq!(
                        (x.t_us, x.lat_deg, x.lon_deg, x.vel_e_mps),
                        (y.t_us, y.lat_deg, y.lon_deg, y.vel_e_mps)
                    )
                }
                _ => assert_eq!(a, b),
            }
        }
    }

    #[test]
    fn truncated_recording_keeps_what_precedes_the_damage() {
        let mut rec = Recorder::with_chunk_size(Cursor::new(Vec::new()), 1024).unwrap();
        for i in 0..50u64 {
            rec.record(
                "uavnav/ul-01/raw/imu",
                &wire::encode(&imu(i * 5000), i as u32),
                i,
                i,
            )
            .unwrap();
        }
        let bytes = rec.finish().unwrap().into_inner();
        let (all, e) = read_recording(&bytes);
        assert!(e.is_none());
        assert_eq!(all.len(), 50);
        let (part, e) = read_recording(&bytes[..bytes.len() / 2]);
        assert!(e.is_some(), "a cut file must report an error");
        assert!(!part.is_empty() && part.len() < 50, "{}", part.len());
        assert_eq!(part[..], all[..part.len()]);
        let (none, e) = read_recording(b"not an mcap file");
        assert!(none.is_empty() && e.is_some());
    }
}
