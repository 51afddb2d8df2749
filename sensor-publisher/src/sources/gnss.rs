//! `ubx:…` and `nmea:…`: a GNSS receiver attached directly.
//!
//! Fixes are stamped with the host's monotonic clock (µs since the source started): a
//! receiver on its own port shares no clock with the IMU, so consumers that need the
//! board's time base use the IBL source instead.
//!
//! NMEA: decoded with [`common::nmea`] — its streaming sentence parser
//! ([`NmeaParser`]), sentence decoder ([`parse_sentence`]) and fix assembler
//! ([`NmeaFixAssembler`]), the same code the firmware uses. `GGA` gives position, fix
//! quality, satellites, HDOP and MSL height (+ geoid separation → ellipsoidal height);
//! `RMC` of the same UTC time adds date, speed and course (and N/E velocity from them);
//! `GSA` and `VTG` join the epoch when the receiver sends them. Any talker id is accepted.
//! A fix is emitted when its epoch is complete (once the assembler has learned which
//! sentences the receiver sends, at the last of them), when the next epoch begins, or
//! when the link goes quiet for a read timeout (so a receiver that sends only `GGA` gets
//! its fixes without waiting for the next epoch).
//!
//! Bad input is counted, never fatal: sentences with a wrong or missing checksum, over
//! 82 characters, with non-printable bytes or cut short by a new `$`, and sentences whose
//! fields do not decode, are all counted in [`LinkStats::checksum_errors`] (rejected
//! sentences; the detail is in [`GnssSource::nmea_counters`]); fixes that fail
//! [`Validate`] are dropped and counted.

use std::collections::VecDeque;
use std::time::Instant;

use common::msg::{LinkStats, Validate};
use common::nmea::{parse_sentence, AssemblerStats, NmeaFixAssembler, NmeaParser, NmeaStats};
use common::ubx::{UbxMessage, UbxParser};

use super::link::Link;
use super::{Endpoint, Event, Next, Source, Timed};

enum Proto {
    Ubx(Box<UbxParser<512>>),
    Nmea(Box<NmeaRx>),
}

/// The NMEA receive chain: sentences → decoded sentences → fixes.
#[derive(Debug, Default)]
struct NmeaRx {
    parser: NmeaParser,
    assembler: NmeaFixAssembler,
    /// Sentences with a valid checksum whose fields did not decode.
    malformed: u64,
}

/// Counters of the NMEA receive chain of a `nmea:` source.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct NmeaCounters {
    /// Sentence framing and checksums ([`NmeaParser`]).
    pub parser: NmeaStats,
    /// Sentences with a valid checksum whose fields did not decode
    /// ([`parse_sentence`] errors).
    pub malformed: u64,
    /// Epoch assembly ([`NmeaFixAssembler`]).
    pub assembler: AssemblerStats,
}

impl NmeaCounters {
    /// Every sentence rejected: bad or missing checksum, too long, non-printable
    /// characters, truncated, or malformed fields.
    pub fn rejected(&self) -> u64 {
        let p = &self.parser;
        p.checksum_errors
            + p.missing_checksum
            + p.too_long
            + p.invalid_chars
            + p.truncated
            + self.malformed
    }

    /// The counters as link statistics: accepted sentences as frames, every rejected
    /// sentence as a checksum error (NMEA has no sequence counter: no lost frames).
    pub fn link_stats(&self) -> LinkStats {
        LinkStats {
            bytes: self.parser.bytes,
            frames_ok: self.parser.sentences_ok - self.malformed.min(self.parser.sentences_ok),
            checksum_errors: self.rejected(),
            lost_frames: 0,
            resyncs: self.parser.resyncs,
            reconnects: 0,
        }
    }
}

/// A GNSS receiver source.
pub struct GnssSource {
    link: Link,
    proto: Proto,
    t0: Instant,
    queue: VecDeque<Timed>,
    buf: Vec<u8>,
    invalid: u64,
}

impl GnssSource {
    /// A u-blox receiver (NAV-PVT).
    pub fn ubx(ep: Endpoint) -> Self {
        Self::with(ep, Proto::Ubx(Box::default()))
    }
    /// An NMEA receiver.
    pub fn nmea(ep: Endpoint) -> Self {
        Self::with(ep, Proto::Nmea(Box::default()))
    }

    /// The NMEA receive counters (`None` for a UBX source).
    pub fn nmea_counters(&self) -> Option<NmeaCounters> {
        match &self.proto {
            Proto::Nmea(rx) => Some(NmeaCounters {
                parser: *rx.parser.stats(),
                malformed: rx.malformed,
                assembler: *rx.assembler.stats(),
            }),
            Proto::Ubx(_) => None,
        }
    }

    /// Fixes dropped because they failed [`Validate`] (for NMEA, those the assembler
    /// dropped included).
    pub fn invalid_fixes(&self) -> u64 {
        match &self.proto {
            Proto::Nmea(rx) => self.invalid + rx.assembler.stats().invalid,
            Proto::Ubx(_) => self.invalid,
        }
    }
    fn with(ep: Endpoint, proto: Proto) -> Self {
        Self {
            link: Link::new(ep),
            proto,
            t0: Instant::now(),
            queue: VecDeque::new(),
            buf: vec![0; 2048],
            invalid: 0,
        }
    }
}

impl Source for GnssSource {
    fn next_event(&mut self) -> Next {
        if let Some(t) = self.queue.pop_front() {
            return Next::Event(t);
        }
        let (n, _) = self.link.read_chunk(&mut self.buf);
        let t_us = self.t0.elapsed().as_micros() as u64;
        let mut fixes = Vec::new();
        match &mut self.proto {
            Proto::Ubx(p) => p.feed(&self.buf[..n], |f| {
                if let Ok(UbxMessage::NavPvt(pvt)) = UbxMessage::from_frame(&f) {
                    fixes.push(pvt.to_gnss_fix(t_us));
                }
            }),
            Proto::Nmea(rx) => {
                let NmeaRx {
                    parser,
                    assembler,
                    malformed,
                } = &mut **rx;
                parser.feed(&self.buf[..n], |body| match parse_sentence(body) {
                    Ok(s) => fixes.extend(assembler.push(&s, t_us)),
                    Err(_) => *malformed += 1,
                });
                if n == 0 {
                    // The link is quiet (a read timeout, or it closed): the open epoch
                    // is complete.
                    fixes.extend(assembler.flush());
                }
            }
        }
        for f in fixes {
            if f.validate().is_ok() {
                self.queue.push_back(Timed {
                    t_us: f.t_us,
                    ev: Event::Gnss(f),
                });
            } else {
                self.invalid += 1;
            }
        }
        match self.queue.pop_front() {
            Some(t) => Next::Event(t),
            None => Next::Idle,
        }
    }
    fn live(&self) -> bool {
        true
    }
    fn link_stats(&self) -> Option<LinkStats> {
        let mut l = match &self.proto {
            Proto::Ubx(p) => {
                let s = p.stats();
                LinkStats {
                    bytes: s.bytes,
                    frames_ok: s.frames_ok,
                    checksum_errors: s.checksum_errors,
                    lost_frames: 0,
                    resyncs: s.resyncs,
                    reconnects: 0,
                }
            }
            Proto::Nmea(_) => self.nmea_counters().unwrap_or_default().link_stats(),
        };
        l.reconnects = self.link.reconnects();
        Some(l)
    }
    fn describe(&self) -> String {
        let k = match self.proto {
            Proto::Ubx(_) => "UBX",
            Proto::Nmea(_) => "NMEA",
        };
        format!("{k} GNSS receiver on {}", self.link.endpoint())
    }
}
