//! MCAP recordings of uavnav topics, and their conversion to replay CSV v1.
//!
//! # File layout
//!
//! - One MCAP **channel per Zenoh key**; the channel topic is the key
//!   (`uavnav/ul-01/raw/imu`).
//! - Each MCAP **message** is the sample's payload exactly as it travelled — the
//!   [`common::wire`] envelope (12-byte header + postcard body), or the plain JSON of
//!   `status/*` and command keys. `log_time` is the reception time at the recorder,
//!   `publish_time` the sample's Zenoh timestamp when it carried one (otherwise the
//!   reception time); both in nanoseconds since the UNIX epoch. `sequence` is the
//!   envelope's sequence number (0 for JSON).
//! - Message encoding [`MESSAGE_ENCODING`] (`uavnav-postcard`) for envelopes, `json` for
//!   JSON payloads, [`RAW_ENCODING`] for anything else; schemas have the encoding
//!   [`SCHEMA_ENCODING`] (`uavnav-postcard`), the name `uavnav.<Type>` (e.g.
//!   `uavnav.ImuSample`) and as data a text describing the envelope and the schema
//!   version, so a reader can tell which build can decode them.
//! - The file is chunked, uncompressed (no C libraries needed), with the usual summary
//!   and indexes, so Foxglove and the `mcap` CLI open it.
//!
//! [`read_recording`] reads every message up to the first damaged record and returns the
//! error separately: a truncated recording (a recorder that was killed) still yields
//! everything before the damage.

use std::collections::{BTreeMap, HashMap};
use std::io::{Seek, Write};

use common::msg::{BaroSample, GnssFix, ImuSample, MagSample, NavState, SelectedNav};
use common::replay::{ReplayMeta, ReplayRecord, ReplayWriter, Truth};
use common::wire::{self, MsgKind, SCHEMA_VERSION};

/// Schema encoding of uavnav channels.
pub const SCHEMA_ENCODING: &str = "uavnav-postcard";
/// Message encoding of channels carrying [`common::wire`] envelopes.
pub const MESSAGE_ENCODING: &str = "uavnav-postcard";
/// Message encoding of payloads that are neither envelopes nor JSON.
pub const RAW_ENCODING: &str = "uavnav-raw";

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
}

/// One recorded sample.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Recorded {
    /// Zenoh key.
    pub topic: String,
    /// Reception time, ns since the UNIX epoch.
    pub log_time_ns: u64,
    /// Publication time, ns since the UNIX epoch.
    pub publish_time_ns: u64,
    /// MCAP message sequence number.
    pub sequence: u32,
    /// Payload bytes as received.
    pub data: Vec<u8>,
}

fn kind_name(k: MsgKind) -> &'static str {
    match k {
        MsgKind::Imu => "ImuSample",
        MsgKind::Mag => "MagSample",
        MsgKind::Baro => "BaroSample",
        MsgKind::Gnss => "GnssFix",
        MsgKind::Nav => "NavState",
        MsgKind::SelectedNav => "SelectedNav",
        MsgKind::Heartbeat => "Heartbeat",
        MsgKind::Vibration => "VibrationMetrics",
        MsgKind::Json => "Json",
    }
}

/// Classify a payload: (message encoding, envelope kind, sequence).
fn classify(data: &[u8]) -> (&'static str, Option<MsgKind>, u32) {
    match wire::read_header(data) {
        Ok(h) => match MsgKind::from_u8(h.kind) {
            Some(MsgKind::Json) | None => (RAW_ENCODING, None, h.seq),
            Some(k) => (MESSAGE_ENCODING, Some(k), h.seq),
        },
        Err(_) => {
            let first = data.iter().find(|b| !b.is_ascii_whitespace());
            if matches!(first, Some(b'{') | Some(b'[')) && std::str::from_utf8(data).is_ok() {
                ("json", None, 0)
            } else {
                (RAW_ENCODING, None, 0)
            }
        }
    }
}

/// Default chunk size of a recording, bytes.
pub const DEFAULT_CHUNK_BYTES: u64 = 64 * 1024;

/// Writes samples to an MCAP file, creating channels and schemas as keys appear.
pub struct Recorder<W: Write + Seek> {
    w: mcap::Writer<W>,
    channels: HashMap<(String, &'static str), u16>,
    schemas: HashMap<u8, u16>,
    /// Messages written.
    pub messages: u64,
}

impl<W: Write + Seek> Recorder<W> {
    /// Start a recording with chunks of [`DEFAULT_CHUNK_BYTES`].
    pub fn new(out: W) -> Result<Self, McapIoError> {
        Self::with_chunk_size(out, DEFAULT_CHUNK_BYTES)
    }

    /// Start a recording with chunks of about `chunk_bytes` (a killed recorder loses at
    /// most the chunk being written).
    pub fn with_chunk_size(out: W, chunk_bytes: u64) -> Result<Self, McapIoError> {
        let w = mcap::WriteOptions::new()
            .compression(None)
            .chunk_size(Some(chunk_bytes))
            .profile("")
            .library(concat!("uavnav-ground ", env!("CARGO_PKG_VERSION")))
            .create(out)?;
        Ok(Self {
            w,
            channels: HashMap::new(),
            schemas: HashMap::new(),
            messages: 0,
        })
    }

    fn schema_for(&mut self, k: MsgKind) -> Result<u16, McapIoError> {
        if let Some(id) = self.schemas.get(&(k as u8)) {
            return Ok(*id);
        }
        let text = format!(
            "uavnav wire envelope, schema version {SCHEMA_VERSION}: bytes 0..2 \"UN\", 2..4 schema version u16 LE, 4 message kind ({} = {}), 5..8 zero, 8..12 sequence u32 LE, then the postcard encoding of common::msg::{} (see common/src/msg.rs and common/src/wire.rs)",
            k as u8,
            kind_name(k),
            kind_name(k)
        );
        let id = self.w.add_schema(
            &format!("uavnav.{}", kind_name(k)),
            SCHEMA_ENCODING,
            text.as_bytes(),
        )?;
        self.schemas.insert(k as u8, id);
        Ok(id)
    }

    /// Record one sample.
    pub fn record(
        &mut self,
        topic: &str,
        data: &[u8],
        log_time_ns: u64,
        publish_time_ns: u64,
    ) -> Result<(), McapIoError> {
        let (enc, kind, seq) = classify(data);
        let key = (topic.to_string(), enc);
        let ch = match self.channels.get(&key) {
            Some(c) => *c,
            None => {
                let schema = match kind {
                    Some(k) => self.schema_for(k)?,
                    None => 0,
                };
                let mut meta = BTreeMap::new();
                meta.insert("zenoh_key".to_string(), topic.to_string());
                let c = self.w.add_channel(schema, topic, enc, &meta)?;
                self.channels.insert(key, c);
                c
            }
        };
        self.w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: ch,
                sequence: seq,
                log_time: log_time_ns,
                publish_time: publish_time_ns,
            },
            data,
        )?;
        self.messages += 1;
        Ok(())
    }

    /// Write the summary and indexes and return the output.
    pub fn finish(mut self) -> Result<W, McapIoError> {
        self.w.finish()?;
        Ok(self.w.into_inner())
    }
}

/// Read every message of a recording, in file order. Returns the messages read before
/// the first damaged record, and that record's error (with the byte count read).
pub fn read_recording(bytes: &[u8]) -> (Vec<Recorded>, Option<McapIoError>) {
    let mut out = Vec::new();
    let stream = match mcap::MessageStream::new(bytes) {
        Ok(s) => s,
        Err(e) => return (out, Some(e.into())),
    };
    for m in stream {
        match m {
            Ok(m) => out.push(Recorded {
                topic: m.channel.topic.clone(),
                log_time_ns: m.log_time,
                publish_time_ns: m.publish_time,
                sequence: m.sequence,
                data: m.data.into_owned(),
            }),
            Err(e) => return (out, Some(e.into())),
        }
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
    fn mcap_reader_sees_channels_schemas_and_times() {
        let (bytes, _) = sample_recording();
        let summary = mcap::Summary::read(&bytes).unwrap().expect("summary");
        let topics: Vec<_> = summary.channels.values().map(|c| c.topic.clone()).collect();
        assert_eq!(topics.len(), 3, "{topics:?}");
        let imu_ch = summary
            .channels
            .values()
            .find(|c| c.topic == "uavnav/ul-01/raw/imu")
            .unwrap();
        assert_eq!(imu_ch.message_encoding, MESSAGE_ENCODING);
        let s = imu_ch.schema.as_ref().unwrap();
        assert_eq!(s.name, "uavnav.ImuSample");
        assert_eq!(s.encoding, SCHEMA_ENCODING);
        let st = summary
            .channels
            .values()
            .find(|c| c.topic.ends_with("status/sensor-publisher"))
            .unwrap();
        assert_eq!(st.message_encoding, "json");
        assert!(st.schema.is_none());
        let stats = summary.stats.unwrap();
        assert_eq!(stats.message_count, 211);
        let msgs: Vec<_> = mcap::MessageStream::new(&bytes)
            .unwrap()
            .collect::<Result<_, _>>()
            .unwrap();
        let first = &msgs[0];
        assert_eq!(first.log_time - first.publish_time, 300_000);
        assert_eq!(first.sequence, 0);
        let (h, m) = wire::decode::<ImuSample>(&first.data).unwrap();
        assert_eq!((h.seq, m), (0, imu(1_000_000)));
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
