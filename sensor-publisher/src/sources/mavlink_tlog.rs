//! `.tlog` telemetry logs (QGroundControl, Mission Planner, MAVProxy) → replay CSV v1.
//!
//! A `.tlog` is a sequence of records: an 8-byte big-endian time stamp (µs since the Unix
//! epoch, when the ground station received the frame) followed by one raw MAVLink frame.
//! Frames go through the same [`FrameDecoder`] and [`Converter`] as the live source, with
//! the log's time stamps as arrival times, so a log converts exactly as the live link
//! would have been published: `imu` rows are the board's point samples (rates and
//! specific force, the replay's `imu` kind, so consumers integrate them over the sample
//! interval as for any rate source), times are the board's clock, and the board's own
//! estimate becomes `truth` rows whose `# truth:` line says that it is the flight
//! controller's estimate, not ground truth. Rows are sorted by time (a GNSS fix's time of
//! validity is older than the IMU samples that arrived with it).

use std::io::{Read, Write};

use common::replay::{ReplayError, ReplayMeta, ReplayRecord, ReplayWriter, Truth};
use serde::Serialize;

use super::mavlink::ConvertStats;
use super::mavlink::Converter;
use super::mavlink_frame::{FrameDecoder, FrameStats, STX_V1, STX_V2};
use super::{Event, Timed};

/// Errors of the conversion.
#[derive(Debug, thiserror::Error)]
pub enum TlogError {
    /// Reading the log failed.
    #[error("reading the log: {0}")]
    Io(#[from] std::io::Error),
    /// Writing the replay failed.
    #[error("writing the replay: {0}")]
    Replay(#[from] ReplayError),
    /// Nothing usable in the log.
    #[error("no MAVLink frame found: is this a .tlog (8-byte time stamp + frame records)?")]
    Empty,
}

/// What a conversion found.
#[derive(Debug, Clone, Serialize)]
pub struct TlogSummary {
    /// Records read (time stamp + frame).
    pub records: u64,
    /// Bytes skipped because no record started there.
    pub skipped_bytes: u64,
    /// Frame counters.
    pub frames: FrameStats,
    /// Samples converted.
    pub samples: ConvertStats,
    /// Rows written.
    pub rows: usize,
    /// The board `[system, component]`.
    pub board: Option<(u8, u8)>,
}

fn frame_len(b: &[u8]) -> Option<usize> {
    match *b.first()? {
        STX_V1 => Some(8 + usize::from(*b.get(1)?)),
        STX_V2 => {
            let len = usize::from(*b.get(1)?);
            let signed = *b.get(2)? & 0x01 != 0;
            Some(12 + len + if signed { 13 } else { 0 })
        }
        _ => None,
    }
}

/// Convert a `.tlog` read from `input` into replay CSV v1 on `out`.
pub fn tlog_to_replay<R: Read, W: Write>(
    mut input: R,
    out: W,
    source_name: &str,
) -> Result<TlogSummary, TlogError> {
    let mut data = Vec::new();
    input.read_to_end(&mut data)?;
    let mut dec = FrameDecoder::new();
    let mut conv = Converter::new();
    let mut events: Vec<Timed> = Vec::new();
    let (mut pos, mut records, mut skipped) = (0usize, 0u64, 0u64);
    let mut t0: Option<u64> = None;
    let mut last_ts: Option<u64> = None;
    while pos + 8 < data.len() {
        let ts = u64::from_be_bytes(data[pos..pos + 8].try_into().unwrap_or([0; 8]));
        let plausible = last_ts.is_none_or(|l| ts.abs_diff(l) < 3_600_000_000);
        let len = frame_len(&data[pos + 8..]).filter(|n| pos + 8 + n <= data.len());
        let Some(n) = len.filter(|_| plausible) else {
            pos += 1;
            skipped += 1;
            continue;
        };
        records += 1;
        last_ts = Some(ts);
        let host_us = ts.saturating_sub(*t0.get_or_insert(ts));
        let mut frames = Vec::new();
        dec.push(&data[pos + 8..pos + 8 + n], |f| frames.push(f));
        dec.discard_partial();
        for f in &frames {
            conv.on_frame(f, host_us, &mut events);
        }
        pos += 8 + n;
    }
    if dec.stats().frames_ok == 0 {
        return Err(TlogError::Empty);
    }
    events.sort_by_key(|e| e.t_us);
    let meta = ReplayMeta {
        source: vec![format!(
            "MAVLink telemetry log {source_name}, board system {} (sensor clock: the board's boot clock)",
            conv.target.map_or(0, |t| t.0)
        )],
        truth: vec![
            "the flight controller's own estimate (ATTITUDE, GLOBAL_POSITION_INT), not ground truth"
                .into(),
        ],
        ..Default::default()
    };
    let mut w = ReplayWriter::with_meta(out, &meta)?;
    let mut rows = 0;
    for e in &events {
        let rec = match &e.ev {
            Event::Imu(s) => ReplayRecord::Imu(*s),
            Event::Mag(s) => ReplayRecord::Mag(*s),
            Event::Baro(s) => ReplayRecord::Baro(*s),
            Event::Gnss(g) => ReplayRecord::Gnss(*g),
            Event::Reference(r) => {
                if r.message == "LOCAL_POSITION_NED" {
                    continue;
                }
                let v = r.vel_ned_mps;
                ReplayRecord::Truth(Truth {
                    t_us: r.t_us,
                    lat_deg: r.lat_deg,
                    lon_deg: r.lon_deg,
                    h_m: r.h_m,
                    vn: v.map(|v| v[0]),
                    ve: v.map(|v| v[1]),
                    vd: v.map(|v| v[2]),
                    roll_deg: r.roll_deg,
                    pitch_deg: r.pitch_deg,
                    yaw_deg: r.yaw_deg,
                })
            }
            _ => continue,
        };
        w.write(&rec)?;
        rows += 1;
    }
    w.flush()?;
    Ok(TlogSummary {
        records,
        skipped_bytes: skipped,
        frames: *dec.stats(),
        samples: conv.stats.clone(),
        rows,
        board: conv.target,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sources::mavlink_frame::encode_v2;
    use ::mavlink::dialects::ardupilotmega::{self as apm, MavMessage};

    #[test]
    fn converts_records_and_skips_garbage() {
        let mut log = Vec::new();
        let t0 = 1_797_033_600_000_000u64;
        for k in 0..20u64 {
            let m = MavMessage::HIGHRES_IMU(apm::HIGHRES_IMU_DATA {
                time_usec: 1_000_000 + k * 10_000,
                zacc: -9.8,
                xgyro: 0.5,
                fields_updated: apm::HighresImuUpdatedFlags::from_bits_truncate(0x3F),
                ..Default::default()
            });
            log.extend((t0 + k * 10_000).to_be_bytes());
            log.extend(encode_v2(1, 1, k as u8, &m));
            if k == 7 {
                log.extend([0xAA, 0x55, 0x00]);
            }
        }
        let mut out = Vec::new();
        let s = tlog_to_replay(log.as_slice(), &mut out, "test.tlog").unwrap();
        assert_eq!(s.records, 20);
        assert_eq!(s.skipped_bytes, 3);
        assert_eq!(s.rows, 20);
        let text = String::from_utf8(out).unwrap();
        let recs = common::replay::read_all(text.as_bytes()).unwrap();
        assert_eq!(recs.0.len(), 20);
        match &recs.0[3] {
            ReplayRecord::Imu(i) => {
                assert_eq!(i.t_us, 1_030_000);
                let (w, f) = i.rate_and_force();
                assert!((w[0] - 0.5).abs() < 1e-6 && (f[2] + 9.8).abs() < 1e-5);
            }
            r => panic!("{r:?}"),
        }
        assert!(text.contains("# truth: the flight controller's own estimate"));
    }

    #[test]
    fn empty_or_foreign_file_is_an_error() {
        let mut out = Vec::new();
        assert!(matches!(
            tlog_to_replay(b"hello world, not a tlog".as_slice(), &mut out, "x"),
            Err(TlogError::Empty)
        ));
    }
}
