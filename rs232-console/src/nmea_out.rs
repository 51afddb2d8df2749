//! NMEA 0183 output of the fused solution, for gpsd, moving maps and EFIS that take a
//! serial GPS/attitude feed.
//!
//! Every sentence is NMEA 0183 v2.3 field layout, `$…*hh` XOR checksum, CR LF, at most 82
//! characters. One *epoch* is sent per output period, on the UTC grid of the rate, in
//! this order (each sentence can be left out with `--nmea-sentences`, except `GGA`):
//!
//! | # | sentence | default talker | content |
//! |---|---|---|---|
//! | 1 | `PSRFEPE` | proprietary | UTC, status A/V, HDOP, EHPE, EVPE (m), EHVE (m/s), EHE (°): the filter's 95 % errors (below) |
//! | 2 | `RMC` | `GN` | UTC, status A/V, position, speed (kn), track (° true), date, mode A/E/N |
//! | 3 | `VTG` | `GN` | track (° true), speed kn and km/h, mode |
//! | 4 | `GSA` | `GN` | mode A, fix 1/2/3, no satellite numbers (`raw/gnss` carries only their count), PDOP/HDOP/VDOP of the last GNSS fix |
//! | 5 | `ZDA` | `GN` | UTC time, day, month, 4-digit year, zone 00:00 |
//! | 6 | `PASHR` | proprietary | UTC, heading (° true), `T`, roll, pitch (°), heave (empty: not estimated), σ roll, σ pitch, σ heading (°), GNSS aiding quality (0 none, 1 GNSS fix), INS status (1 valid, 0 not) |
//! | 7 | `HDT` | `GN` | true heading of the fused attitude (gpsd accepts only `GP`, `GN` or `HC` here) |
//! | 8 | `GST` | `GN` | UTC, RMS (empty), error ellipse major/minor σ (m) and orientation (°), σ latitude, σ longitude, σ altitude (m) |
//! | 9 | `GGA` | `GN` | UTC, position, quality (1 fix, 6 dead reckoning, 0 invalid), satellites, HDOP, MSL altitude, geoid separation |
//! | 10 | `XDR` | `II` | pitch and roll as angle transducers `A,…,D,PTCH` and `A,…,D,ROLL` (OpenCPN, many EFIS) |
//! | 11 | `PUAVATT` | proprietary | `$PUAVATT,<t_s>,<roll_deg>,<pitch_deg>,<yaw_deg>,<status>`: sensor time s, Z-Y-X Euler angles 0.01°, status `V` valid / `D` degraded / `A` aligning / `X` invalid (uavnav's own tools) |
//!
//! The order is what gpsd (3.22) needs to report exactly one TPV per epoch with every
//! field of that epoch: gpsd takes the last sentence of an epoch that carries a time it
//! latches (`RMC` with status A, `PASHR`, `PSRFEPE`, `GGA`) as the end of its reporting
//! cycle, so `GGA`, which always carries the time, is the last of those; `PSRFEPE` opens
//! every epoch, so gpsd learns that cycle end before any other sentence of the second
//! epoch; `PASHR` comes before `HDT` (gpsd takes pitch and roll from it only then) and
//! `GST` after `HDT` (before it, gpsd writes an invalid ATT object). The first epoch after
//! output starts (or after a time without UTC) carries `PSRFEPE`, `ZDA` and `GGA` only —
//! a full first epoch would give several TPVs while gpsd learns the cycle.
//!
//! Invalid or stale solution: the time and date fields stay filled (while UTC is known),
//! position, speed, track, altitude and errors are empty, `GGA` quality 0, `RMC` status V
//! and mode N, `GSA` fix 1, `PSRFEPE` status V; `PASHR`, `HDT` and `XDR` are left out
//! while the attitude is invalid (`HDT` also while the heading is), `PUAVATT` says `X`.
//!
//! Errors: `GST` gives the filter's 1σ in north (latitude), east (longitude) and down;
//! the ellipse is the larger and smaller of the horizontal σ along north/east (the filter's
//! north-east correlation is not published). `PSRFEPE` gives 95 % values: EHPE =
//! 2.45·√((σN²+σE²)/2) (radius of 95 % of a circular normal error), EVPE = 1.96·σD,
//! EHVE = 2.45·√((σvN²+σvE²)/2), EHE = 1.96·σψ — gpsd reports EHPE as `eph` (from
//! `HDOP` alone, ×19 m, without it).
//!
//! Altitude is MSL using the geoid separation reported with the last fix (ellipsoidal
//! height − MSL height); when no separation is known it is written as 0 and the altitude
//! is ellipsoidal.

use common::msg::{GnssFix, NavFlags, NavState, SolutionStatus, UtcTime};

pub use common::nmea::checksum;

/// Longest sentence NMEA 0183 allows, `$` to LF.
pub const MAX_SENTENCE_LEN: usize = 82;

/// `$` + body + `*hh\r\n`.
pub fn sentence(body: &str) -> String {
    format!("${body}*{:02X}\r\n", checksum(body))
}

/// `utc` advanced by `dt_us` microseconds (may be negative), across day boundaries.
pub fn advance(utc: &UtcTime, dt_us: i64) -> UtcTime {
    utc.advanced_by_us(dt_us)
}

/// One sentence of the output set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Sentence {
    /// `$PSRFEPE` estimated errors.
    Epe,
    /// `RMC`.
    Rmc,
    /// `VTG`.
    Vtg,
    /// `GSA`.
    Gsa,
    /// `ZDA`.
    Zda,
    /// `$PASHR` attitude.
    Pashr,
    /// `HDT`.
    Hdt,
    /// `GST`.
    Gst,
    /// `GGA`.
    Gga,
    /// `XDR` pitch and roll.
    Xdr,
    /// `$PUAVATT`.
    Puavatt,
}

impl Sentence {
    /// Every sentence, in output order.
    pub const ALL: [Sentence; 11] = [
        Self::Epe,
        Self::Rmc,
        Self::Vtg,
        Self::Gsa,
        Self::Zda,
        Self::Pashr,
        Self::Hdt,
        Self::Gst,
        Self::Gga,
        Self::Xdr,
        Self::Puavatt,
    ];

    /// Name as written in `--nmea-sentences`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Epe => "PSRFEPE",
            Self::Rmc => "RMC",
            Self::Vtg => "VTG",
            Self::Gsa => "GSA",
            Self::Zda => "ZDA",
            Self::Pashr => "PASHR",
            Self::Hdt => "HDT",
            Self::Gst => "GST",
            Self::Gga => "GGA",
            Self::Xdr => "XDR",
            Self::Puavatt => "PUAVATT",
        }
    }

    /// The longest this sentence can be, `$` to LF, with any talker. Each field has a
    /// bounded width (values outside it are written as an empty field); the property test
    /// checks every generated sentence against this.
    pub fn max_len(self) -> usize {
        // Body lengths of the widest case, plus `$`, `*hh` and CR LF (6).
        let body = match self {
            // PSRFEPE,hhmmss.ss,A,99.9,99999.9,99999.9,999.99,999.9
            Self::Epe => 8 + 10 + 2 + 5 + 8 + 8 + 7 + 5,
            // GNRMC,hhmmss.ss,A,ddmm.mmmmm,N,dddmm.mmmmm,E,9999.99,359.9,ddmmyy,,,A
            Self::Rmc => 6 + 10 + 2 + 11 + 2 + 12 + 2 + 8 + 6 + 7 + 3 + 1,
            // GNVTG,359.9,T,,M,9999.99,N,18519.98,K,A
            Self::Vtg => 6 + 6 + 2 + 2 + 8 + 2 + 9 + 2 + 1,
            // GNGSA,A,3,+12 empty,99.9,99.9,99.9
            Self::Gsa => 6 + 2 + 2 + 12 + 5 + 5 + 4,
            // GNZDA,hhmmss.ss,dd,mm,yyyy,00,00
            Self::Zda => 6 + 10 + 3 + 3 + 5 + 3 + 2,
            // PASHR,hhmmss.ss,359.99,T,-180.00,-90.00,,99.999,99.999,99.999,1,1
            Self::Pashr => 6 + 10 + 7 + 2 + 8 + 7 + 1 + 7 + 7 + 7 + 2 + 1,
            // GNHDT,359.9,T
            Self::Hdt => 6 + 6 + 1,
            // GNGST,hhmmss.ss,,9999.99,9999.99,90.0,9999.99,9999.99,9999.99
            Self::Gst => 6 + 10 + 1 + 8 + 8 + 5 + 8 + 8 + 7,
            // GNGGA,hhmmss.ss,ddmm.mmmmm,N,dddmm.mmmmm,E,6,99,99.9,-9999.9,M,-999.9,M,,
            Self::Gga => 6 + 10 + 11 + 2 + 12 + 2 + 2 + 3 + 5 + 8 + 2 + 7 + 2 + 1,
            // IIXDR,A,-90.0,D,PTCH,A,-180.0,D,ROLL
            Self::Xdr => 6 + 2 + 6 + 2 + 5 + 2 + 7 + 2 + 4,
            // PUAVATT,99999999.999,-180.00,-90.00,359.99,X
            Self::Puavatt => 8 + 13 + 8 + 7 + 7 + 1,
        };
        body + 6
    }
}

/// Errors of the NMEA output configuration.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum NmeaConfigError {
    /// A talker id is not two upper-case letters.
    #[error("talker `{0}` must be two upper-case letters (e.g. GN, GP, HC, II)")]
    BadTalker(String),
    /// An unknown sentence name.
    #[error(
        "unknown sentence `{0}`; known: PSRFEPE RMC VTG GSA ZDA PASHR HDT GST GGA XDR PUAVATT"
    )]
    UnknownSentence(String),
    /// GGA left out.
    #[error("the sentence set must contain GGA (it ends gpsd's reporting cycle)")]
    NoGga,
}

/// Talker ids used for the sentences.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Talkers {
    /// Position and time sentences (GGA, RMC, VTG, GSA, GST, ZDA). Default `GN`
    /// (multi-constellation; `GP` for consumers that only know GPS).
    pub position: String,
    /// HDT. Default `GN`; gpsd drops `HE` (gyro) heading, it takes `GP`, `GN` or `HC`.
    pub heading: String,
    /// XDR. Default `II` (integrated instrumentation).
    pub transducer: String,
}

impl Default for Talkers {
    fn default() -> Self {
        Self {
            position: "GN".into(),
            heading: "GN".into(),
            transducer: "II".into(),
        }
    }
}

impl Talkers {
    /// Talkers checked to be two upper-case letters each.
    pub fn new(position: &str, heading: &str, transducer: &str) -> Result<Self, NmeaConfigError> {
        for t in [position, heading, transducer] {
            if t.len() != 2 || !t.bytes().all(|b| b.is_ascii_uppercase()) {
                return Err(NmeaConfigError::BadTalker(t.into()));
            }
        }
        Ok(Self {
            position: position.into(),
            heading: heading.into(),
            transducer: transducer.into(),
        })
    }
}

/// What the NMEA output sends.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NmeaConfig {
    /// Talker ids.
    pub talkers: Talkers,
    /// Enabled sentences, in output order.
    pub sentences: Vec<Sentence>,
}

impl Default for NmeaConfig {
    fn default() -> Self {
        Self {
            talkers: Talkers::default(),
            sentences: Sentence::ALL.to_vec(),
        }
    }
}

impl NmeaConfig {
    /// The sentence set from a comma-separated list of names (any order, case-insensitive;
    /// output order stays the documented one). Must contain GGA.
    pub fn parse_sentences(list: &str) -> Result<Vec<Sentence>, NmeaConfigError> {
        let mut v = Vec::new();
        for w in list.split(',').map(str::trim).filter(|w| !w.is_empty()) {
            let s = Sentence::ALL
                .into_iter()
                .find(|s| {
                    s.name().eq_ignore_ascii_case(w)
                        || (w.eq_ignore_ascii_case("EPE") && *s == Sentence::Epe)
                })
                .ok_or_else(|| NmeaConfigError::UnknownSentence(w.into()))?;
            if !v.contains(&s) {
                v.push(s);
            }
        }
        if !v.contains(&Sentence::Gga) {
            return Err(NmeaConfigError::NoGga);
        }
        v.sort();
        Ok(v)
    }

    /// The longest epoch of the enabled sentences, bytes.
    pub fn max_bytes_per_epoch(&self) -> usize {
        self.sentences.iter().map(|s| s.max_len()).sum()
    }

    /// The highest output rate a line of `baud` (8N1: 10 bits a byte) carries with the
    /// longest epochs, Hz.
    pub fn max_rate_hz(&self, baud: u32) -> f64 {
        f64::from(baud) / 10.0 / self.max_bytes_per_epoch() as f64
    }

    /// `Ok` if `rate_hz` fits `baud`, else the reason for the operator.
    pub fn check_rate(&self, rate_hz: f64, baud: u32) -> Result<(), String> {
        let max = self.max_rate_hz(baud);
        if rate_hz <= max + 1e-9 {
            Ok(())
        } else {
            Err(format!(
                "NMEA at {rate_hz} Hz needs up to {:.0} bytes/s ({} bytes an epoch: {}), but {baud} baud carries {:.0} bytes/s: at most {:.2} Hz (leave sentences out with --nmea-sentences or raise the baud rate)",
                rate_hz * self.max_bytes_per_epoch() as f64,
                self.max_bytes_per_epoch(),
                self.sentences.iter().map(|s| s.name()).collect::<Vec<_>>().join(","),
                f64::from(baud) / 10.0,
                (max * 100.0).floor() / 100.0
            ))
        }
    }
}

/// The input of one output epoch.
#[derive(Debug, Clone, Copy, Default)]
pub struct Epoch<'a> {
    /// UTC of the epoch (on the output grid); `None` while no receiver has given UTC.
    pub utc: Option<UtcTime>,
    /// The solution at the epoch; `None` when there is none or it is stale.
    pub nav: Option<&'a NavState>,
    /// The last GNSS fix (satellites, DOPs, geoid separation), if recent.
    pub gnss: Option<&'a GnssFix>,
    /// The first epoch of a stream (see the module documentation).
    pub first: bool,
}

/// `v` with `prec` decimals if finite and within `[lo, hi]`, else an empty field.
fn num(v: f64, prec: usize, lo: f64, hi: f64) -> String {
    let r = (v * 10f64.powi(prec as i32)).round() / 10f64.powi(prec as i32);
    if r.is_finite() && (lo..=hi).contains(&r) {
        let s = format!("{r:.prec$}");
        // No "-0.0".
        if s.starts_with('-') && s[1..].bytes().all(|b| b == b'0' || b == b'.') {
            s[1..].to_string()
        } else {
            s
        }
    } else {
        String::new()
    }
}

fn opt_num(v: Option<f64>, prec: usize, lo: f64, hi: f64) -> String {
    v.map_or(String::new(), |x| num(x, prec, lo, hi))
}

/// `ddmm.mmmmm,N` (or `,` when invalid).
fn lat_field(lat_deg: f64) -> String {
    if !lat_deg.is_finite() || lat_deg.abs() > 90.0 {
        return ",".into();
    }
    let h = if lat_deg < 0.0 { 'S' } else { 'N' };
    let (d, m) = deg_min(lat_deg.abs());
    format!("{d:02}{m:08.5},{h}")
}

/// `dddmm.mmmmm,E` (or `,` when invalid).
fn lon_field(lon_deg: f64) -> String {
    if !lon_deg.is_finite() || lon_deg.abs() > 180.0 {
        return ",".into();
    }
    let h = if lon_deg < 0.0 { 'W' } else { 'E' };
    let (d, m) = deg_min(lon_deg.abs());
    format!("{d:03}{m:08.5},{h}")
}

/// Whole degrees and minutes rounded to 0.00001', carrying a rounded 60' into the degrees.
fn deg_min(a: f64) -> (u32, f64) {
    let total = (a * 60.0 * 100_000.0).round() as u64;
    let d = total / 6_000_000;
    let m = (total % 6_000_000) as f64 / 100_000.0;
    (d as u32, m)
}

fn time_field(u: Option<&UtcTime>) -> String {
    u.map_or(String::new(), |u| {
        format!(
            "{:02}{:02}{:02}.{:02}",
            u.hour,
            u.minute,
            u.second,
            (u.nanos / 10_000_000).min(99)
        )
    })
}

fn date_field(u: Option<&UtcTime>) -> String {
    u.map_or(String::new(), |u| {
        format!("{:02}{:02}{:02}", u.day, u.month, u.year % 100)
    })
}

/// `utc` with its sub-second part cut to the 0.01 s the time fields carry, so that every
/// sentence of an epoch shows one time (the grid of any rate up to 100 Hz is on it).
pub fn to_centiseconds(u: &UtcTime) -> UtcTime {
    UtcTime {
        nanos: u.nanos / 10_000_000 * 10_000_000,
        ..*u
    }
}

struct Values {
    pos_ok: bool,
    hgt_ok: bool,
    vel_ok: bool,
    att_ok: bool,
    hdg_ok: bool,
    dead_reckoning: bool,
}

fn values(nav: Option<&NavState>) -> Values {
    let Some(n) = nav else {
        return Values {
            pos_ok: false,
            hgt_ok: false,
            vel_ok: false,
            att_ok: false,
            hdg_ok: false,
            dead_reckoning: false,
        };
    };
    let f = n.flags;
    let pos_ok = f.has(NavFlags::POSITION_VALID)
        && n.status >= SolutionStatus::Degraded
        && n.lat_deg.is_finite()
        && n.lon_deg.is_finite();
    let att_ok = f.has(NavFlags::ATTITUDE_VALID) && n.status >= SolutionStatus::Aligning;
    Values {
        pos_ok,
        hgt_ok: pos_ok && f.has(NavFlags::HEIGHT_VALID),
        vel_ok: pos_ok && f.has(NavFlags::VELOCITY_VALID),
        att_ok,
        hdg_ok: att_ok && f.has(NavFlags::HEADING_VALID),
        dead_reckoning: f.has(NavFlags::DEAD_RECKONING) || n.status == SolutionStatus::Degraded,
    }
}

/// 95 % radius of a circular normal horizontal error with per-axis σ `a`, `b`.
fn r95(a: f64, b: f64) -> f64 {
    2.4477 * ((a * a + b * b) / 2.0).sqrt()
}

/// All sentences of one output epoch.
pub fn epoch(e: &Epoch<'_>, cfg: &NmeaConfig) -> Vec<String> {
    let utc = e.utc.as_ref().map(to_centiseconds);
    let utc = utc.as_ref();
    let v = values(e.nav);
    let nav = e.nav;
    let t = &cfg.talkers.position;
    let tf = time_field(utc);
    let g = e.gnss;
    let quality = match (v.pos_ok, v.dead_reckoning) {
        (false, _) => 0,
        (true, true) => 6,
        (true, false) => 1,
    };
    let mode = match (v.pos_ok, v.dead_reckoning) {
        (false, _) => 'N',
        (true, true) => 'E',
        (true, false) => 'A',
    };
    let (lat, lon) = match nav {
        Some(n) if v.pos_ok => (lat_field(n.lat_deg), lon_field(n.lon_deg)),
        _ => (",".to_string(), ",".to_string()),
    };
    let (speed_mps, track_deg) = match nav {
        Some(n) if v.vel_ok => {
            let [vn, ve, _] = n.vel_ned_mps;
            (
                Some(vn.hypot(ve)),
                Some(common::geo::wrap_360(ve.atan2(vn).to_degrees())),
            )
        }
        _ => (None, None),
    };
    let kn = opt_num(speed_mps.map(|s| s * 3600.0 / 1852.0), 2, 0.0, 9999.99);
    let kmh = opt_num(speed_mps.map(|s| s * 3.6), 2, 0.0, 18519.98);
    // 359.95..360 rounds to 360.0: write 0.0.
    let track = opt_num(
        track_deg.map(|x| if x >= 359.95 { 0.0 } else { x }),
        1,
        0.0,
        359.9,
    );
    let sep = g.and_then(|g| g.height_msl_m.map(|msl| g.height_ellipsoid_m - msl));
    let sep_v = sep.unwrap_or(0.0);
    let hdop = opt_num(g.and_then(|g| g.hdop), 1, 0.0, 99.9);
    let sg = nav.map(|n| n.sigma);
    let mut out = Vec::new();
    for &s in &cfg.sentences {
        if e.first && !matches!(s, Sentence::Epe | Sentence::Zda | Sentence::Gga) {
            continue;
        }
        let body = match s {
            Sentence::Epe => {
                let (st, ehpe, evpe, ehve, ehe) = match sg {
                    Some(sg) if v.pos_ok => (
                        'A',
                        num(r95(sg.pos_ned_m[0], sg.pos_ned_m[1]), 1, 0.0, 99999.9),
                        if v.hgt_ok {
                            num(1.96 * sg.pos_ned_m[2], 1, 0.0, 99999.9)
                        } else {
                            String::new()
                        },
                        if v.vel_ok {
                            num(r95(sg.vel_ned_mps[0], sg.vel_ned_mps[1]), 2, 0.0, 999.99)
                        } else {
                            String::new()
                        },
                        if v.hdg_ok {
                            num(1.96 * sg.att_rad[2].to_degrees(), 1, 0.0, 999.9)
                        } else {
                            String::new()
                        },
                    ),
                    _ => (
                        'V',
                        String::new(),
                        String::new(),
                        String::new(),
                        String::new(),
                    ),
                };
                let hd = if v.pos_ok {
                    hdop.clone()
                } else {
                    String::new()
                };
                format!("PSRFEPE,{tf},{st},{hd},{ehpe},{evpe},{ehve},{ehe}")
            }
            Sentence::Rmc => format!(
                "{t}RMC,{tf},{},{lat},{lon},{kn},{track},{},,,{mode}",
                if v.pos_ok { 'A' } else { 'V' },
                date_field(utc)
            ),
            Sentence::Vtg => format!("{t}VTG,{track},T,,M,{kn},N,{kmh},K,{mode}"),
            Sentence::Gsa => {
                let fix = match (v.pos_ok, v.hgt_ok) {
                    (false, _) => 1,
                    (true, false) => 2,
                    (true, true) => 3,
                };
                let dop = |x: Option<f64>| {
                    if v.pos_ok {
                        opt_num(x, 1, 0.0, 99.9)
                    } else {
                        String::new()
                    }
                };
                format!(
                    "{t}GSA,A,{fix},,,,,,,,,,,,,{},{},{}",
                    dop(g.and_then(|g| g.pdop)),
                    dop(g.and_then(|g| g.hdop)),
                    dop(g.and_then(|g| g.vdop))
                )
            }
            Sentence::Zda => match utc {
                Some(u) => format!(
                    "{t}ZDA,{tf},{:02},{:02},{:04},00,00",
                    u.day, u.month, u.year
                ),
                None => format!("{t}ZDA,,,,,,"),
            },
            Sentence::Pashr => {
                let Some(n) = nav.filter(|_| v.att_ok) else {
                    continue;
                };
                let hdg = if v.hdg_ok {
                    num(heading(n.yaw_deg, 2), 2, 0.0, 359.99)
                } else {
                    String::new()
                };
                let sa = n.sigma.att_rad;
                let sh = if v.hdg_ok {
                    num(sa[2].to_degrees(), 3, 0.0, 99.999)
                } else {
                    String::new()
                };
                format!(
                    "PASHR,{tf},{hdg},T,{},{},,{},{},{sh},{},{}",
                    num(n.roll_deg, 2, -180.0, 180.0),
                    num(n.pitch_deg, 2, -90.0, 90.0),
                    num(sa[0].to_degrees(), 3, 0.0, 99.999),
                    num(sa[1].to_degrees(), 3, 0.0, 99.999),
                    u8::from(v.pos_ok && n.flags.has(NavFlags::GNSS_FUSED)),
                    u8::from(n.status == SolutionStatus::Valid),
                )
            }
            Sentence::Hdt => {
                let Some(n) = nav.filter(|_| v.hdg_ok) else {
                    continue;
                };
                format!(
                    "{}HDT,{},T",
                    cfg.talkers.heading,
                    num(heading(n.yaw_deg, 1), 1, 0.0, 359.9)
                )
            }
            Sentence::Gst => match sg {
                Some(sg) if v.pos_ok => {
                    let [sn, se, sd] = sg.pos_ned_m;
                    let f = |x: f64| num(x, 2, 0.0, 9999.99);
                    let orient = if sn >= se { "0.0" } else { "90.0" };
                    format!(
                        "{t}GST,{tf},,{},{},{orient},{},{},{}",
                        f(sn.max(se)),
                        f(sn.min(se)),
                        f(sn),
                        f(se),
                        if v.hgt_ok { f(sd) } else { String::new() }
                    )
                }
                _ => format!("{t}GST,{tf},,,,,,,"),
            },
            Sentence::Gga => {
                let alt = match nav {
                    Some(n) if v.hgt_ok => num(n.height_m - sep_v, 1, -9999.9, 99999.9),
                    _ => String::new(),
                };
                let sep_f = if v.hgt_ok {
                    num(sep_v, 1, -999.9, 999.9)
                } else {
                    String::new()
                };
                let nsv = g.map_or(0, |g| g.num_sv.min(99));
                let hd = if v.pos_ok {
                    hdop.clone()
                } else {
                    String::new()
                };
                format!("{t}GGA,{tf},{lat},{lon},{quality},{nsv:02},{hd},{alt},M,{sep_f},M,,")
            }
            Sentence::Xdr => {
                let Some(n) = nav.filter(|_| v.att_ok) else {
                    continue;
                };
                format!(
                    "{}XDR,A,{},D,PTCH,A,{},D,ROLL",
                    cfg.talkers.transducer,
                    num(n.pitch_deg, 1, -90.0, 90.0),
                    num(n.roll_deg, 1, -180.0, 180.0)
                )
            }
            Sentence::Puavatt => {
                let (ts, r, p, y, st) = match nav {
                    Some(n) => (
                        num(n.t_us as f64 * 1e-6, 3, 0.0, 99_999_999.999),
                        num(n.roll_deg, 2, -180.0, 180.0),
                        num(n.pitch_deg, 2, -90.0, 90.0),
                        num(heading(n.yaw_deg, 2), 2, 0.0, 359.99),
                        match n.status {
                            SolutionStatus::Valid => 'V',
                            SolutionStatus::Degraded => 'D',
                            SolutionStatus::Aligning => 'A',
                            SolutionStatus::Invalid => 'X',
                        },
                    ),
                    None => (
                        String::new(),
                        String::new(),
                        String::new(),
                        String::new(),
                        'X',
                    ),
                };
                format!("PUAVATT,{ts},{r},{p},{y},{st}")
            }
        };
        out.push(sentence(&body));
    }
    out
}

/// Heading in [0, 360) that stays below 360 after rounding to `prec` decimals.
fn heading(yaw_deg: f64, prec: i32) -> f64 {
    let h = common::geo::wrap_360(yaw_deg);
    let step = 10f64.powi(-prec);
    if (h / step).round() * step >= 360.0 {
        0.0
    } else {
        h
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_checksum() {
        // The classic example sentence from NMEA documentation.
        let s = sentence("GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,");
        assert_eq!(
            s,
            "$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47\r\n"
        );
    }

    #[test]
    fn coordinates() {
        assert_eq!(lat_field(48.1173), "4807.03800,N");
        assert_eq!(lon_field(-11.516_666_67), "01131.00000,W");
        assert_eq!(lat_field(-0.999_999_999_9), "0100.00000,S");
        assert_eq!(lon_field(179.999_999_99), "18000.00000,E");
    }

    #[test]
    fn utc_advances_over_midnight_and_year() {
        let u = UtcTime {
            year: 2026,
            month: 12,
            day: 31,
            hour: 23,
            minute: 59,
            second: 59,
            nanos: 500_000_000,
        };
        let v = advance(&u, 700_000);
        assert_eq!(
            (v.year, v.month, v.day, v.hour, v.minute, v.second),
            (2027, 1, 1, 0, 0, 0)
        );
        assert_eq!(v.nanos, 200_000_000);
    }

    fn utc() -> UtcTime {
        UtcTime {
            year: 2026,
            month: 6,
            day: 1,
            hour: 10,
            minute: 0,
            second: 0,
            nanos: 200_000_000,
        }
    }

    #[test]
    fn invalid_solution_has_empty_fields_but_keeps_the_time() {
        let nav = NavState {
            quat_nb: [1.0, 0.0, 0.0, 0.0],
            lat_deg: 50.0,
            lon_deg: 14.0,
            height_m: -8.2,
            ..Default::default()
        };
        let e = Epoch {
            utc: Some(utc()),
            nav: Some(&nav),
            ..Default::default()
        };
        let s = epoch(&e, &NmeaConfig::default());
        let gga = s.iter().find(|x| x.contains("GGA")).unwrap();
        assert!(
            gga.starts_with("$GNGGA,100000.20,,,,,0,00,,,M,,M,,*"),
            "{gga}"
        );
        let rmc = s.iter().find(|x| x.contains("RMC")).unwrap();
        assert!(
            rmc.starts_with("$GNRMC,100000.20,V,,,,,,,010626,,,N*"),
            "{rmc}"
        );
        assert!(s.iter().all(|x| !x.contains("HDT") && !x.contains("PASHR")));
        assert!(s.last().unwrap().contains(",X*"));
        // GGA is the last sentence carrying a time that gpsd latches.
        let i_gga = s.iter().position(|x| x.contains("GGA")).unwrap();
        assert!(s[i_gga + 1..]
            .iter()
            .all(|x| !x.contains("RMC") && !x.contains("PSRFEPE")));
    }

    #[test]
    fn first_epoch_is_time_only() {
        let e = Epoch {
            utc: Some(utc()),
            first: true,
            ..Default::default()
        };
        let s = epoch(&e, &NmeaConfig::default());
        assert_eq!(s.len(), 3, "{s:?}");
        assert!(s[0].starts_with("$PSRFEPE,100000.20,V"));
        assert!(s[1].starts_with("$GNZDA,100000.20,01,06,2026,00,00*"));
        assert!(s[2].starts_with("$GNGGA,100000.20,"));
    }

    #[test]
    fn sentence_lists_and_budget() {
        assert_eq!(
            NmeaConfig::parse_sentences("gga,RMC,rmc").unwrap(),
            vec![Sentence::Rmc, Sentence::Gga]
        );
        assert_eq!(
            NmeaConfig::parse_sentences("RMC"),
            Err(NmeaConfigError::NoGga)
        );
        assert!(NmeaConfig::parse_sentences("GGA,FOO").is_err());
        let all = NmeaConfig::default();
        assert!(all.max_bytes_per_epoch() < 700);
        assert!(all
            .sentences
            .iter()
            .all(|s| s.max_len() <= MAX_SENTENCE_LEN));
        let e = all.check_rate(50.0, 4800).unwrap_err();
        assert!(e.contains("4800 baud carries 480 bytes/s"), "{e}");
        assert!(all.check_rate(1.0, 9600).is_ok());
        assert!(Talkers::new("GN", "HE", "ii").is_err());
        assert!(Talkers::new("GP", "HC", "II").is_ok());
    }
}
