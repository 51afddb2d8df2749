//! One console session: bytes in, reply lines out.
//!
//! The session is a pure state machine over a [`Unit`]: [`Session::input`] takes raw
//! bytes from the serial port and returns what to write back; [`Session::tick`] produces
//! periodic output (streams, NMEA, capture progress). It never blocks on the port and
//! never panics on input.
//!
//! Safety rules:
//! - privileged commands ([`Command::privileged`]) need service mode, entered with
//!   `unlock CODE` and left with `lock` or after the idle timeout; three wrong codes lock
//!   `unlock` out for a minute;
//! - an over-long line, a line of binary garbage or more than
//!   [`SessionConfig::max_lines_per_s`] lines per second are answered with an error (once
//!   per burst) and dropped.

use std::time::{Duration, Instant};

use serde_json::{json, Value};

use crate::command::{self, CaptureKind, Command, Format, StreamKind, USAGE};
use crate::line::{LineEvent, LineReader};
use crate::nmea_out::NmeaConfig;
use crate::nmea_stream::NmeaStream;
use crate::unit::{CaptureProgress, Snapshot, Unit};
use common::msg::{NavFlags, NavState, SolutionStatus};

/// Session settings.
#[derive(Debug, Clone)]
pub struct SessionConfig {
    /// Code that unlocks service mode.
    pub service_code: String,
    /// Service mode ends after this long without input.
    pub service_idle: Duration,
    /// Longest accepted line, bytes.
    pub max_line: usize,
    /// Input lines per second above which the rest are dropped.
    pub max_lines_per_s: u32,
    /// Version string for `version`.
    pub version: String,
    /// NMEA sentences and talkers.
    pub nmea: NmeaConfig,
    /// Baud rate of the port (8N1): NMEA rates whose sentences do not fit are refused.
    pub baud: u32,
    /// A solution older than this is reported as stale, s.
    pub stale_after_s: f64,
}

impl Default for SessionConfig {
    fn default() -> Self {
        Self {
            service_code: "uavnav".into(),
            service_idle: Duration::from_secs(300),
            max_line: crate::line::DEFAULT_MAX_LINE,
            max_lines_per_s: 20,
            version: env!("CARGO_PKG_VERSION").into(),
            nmea: NmeaConfig::default(),
            baud: 115_200,
            stale_after_s: 0.5,
        }
    }
}

struct Periodic {
    period: Duration,
    next: Instant,
}

impl Periodic {
    fn new(rate_hz: f64, now: Instant) -> Self {
        Self {
            period: Duration::from_secs_f64(1.0 / rate_hz),
            next: now,
        }
    }
    fn due(&mut self, now: Instant) -> bool {
        if now < self.next {
            return false;
        }
        self.next += self.period;
        if self.next < now {
            // Fell behind (slow port): skip rather than burst.
            self.next = now + self.period;
        }
        true
    }
}

/// A console session.
pub struct Session {
    cfg: SessionConfig,
    reader: LineReader,
    format: Format,
    service_until: Option<Instant>,
    failed_unlocks: u32,
    unlock_blocked_until: Option<Instant>,
    stream: Option<(StreamKind, Periodic)>,
    nmea: Option<NmeaStream>,
    window_start: Instant,
    window_lines: u32,
    flood_reported: bool,
    capture_running: bool,
    capture_report: Option<Periodic>,
    /// Errors answered since start (bad lines, garbage, floods, refused commands).
    pub errors: u64,
}

fn fmt_opt(v: Option<f64>, prec: usize) -> String {
    v.map_or("-".into(), |x| format!("{x:.prec$}"))
}

impl Session {
    /// A new session, starting locked and human-readable.
    pub fn new(cfg: SessionConfig, now: Instant) -> Self {
        let reader = LineReader::new(cfg.max_line);
        Self {
            cfg,
            reader,
            format: Format::Human,
            service_until: None,
            failed_unlocks: 0,
            unlock_blocked_until: None,
            stream: None,
            nmea: None,
            window_start: now,
            window_lines: 0,
            flood_reported: false,
            capture_running: false,
            capture_report: None,
            errors: 0,
        }
    }

    /// True while service mode is unlocked.
    pub fn service_mode(&self, now: Instant) -> bool {
        self.service_until.is_some_and(|t| now < t)
    }

    /// Greeting written when the port opens (ASCII); none in NMEA mode, where a listener
    /// expects sentences only.
    pub fn banner(&self) -> Vec<String> {
        if self.nmea.is_some() {
            return Vec::new();
        }
        vec![format!(
            "uavnav rs232-console {} - type `help`\r\n",
            self.cfg.version
        )]
    }

    /// True while NMEA output is on.
    pub fn nmea_on(&self) -> bool {
        self.nmea.is_some()
    }

    /// The NMEA stream, while on (its counters).
    pub fn nmea_stream(&self) -> Option<&NmeaStream> {
        self.nmea.as_ref()
    }

    fn error(&mut self, msg: &str) -> String {
        self.errors += 1;
        match self.format {
            Format::Human => format!("error: {msg}\r\n"),
            Format::Json => format!("{}\r\n", json!({"ok": false, "error": msg})),
        }
    }

    fn ok_text(&self, kind: &str, human: String, value: Value) -> String {
        match self.format {
            Format::Human => {
                let mut s = human.replace('\n', "\r\n");
                if !s.ends_with("\r\n") {
                    s.push_str("\r\n");
                }
                s
            }
            Format::Json => {
                let mut v = json!({"ok": true, "type": kind});
                if let (Some(m), Value::Object(o)) = (v.as_object_mut(), value) {
                    m.extend(o);
                }
                format!("{v}\r\n")
            }
        }
    }

    /// Handle bytes received from the port.
    pub fn input(&mut self, bytes: &[u8], unit: &mut dyn Unit, now: Instant) -> Vec<String> {
        let mut events = Vec::new();
        self.reader.push(bytes, &mut events);
        let mut out = Vec::new();
        for ev in events {
            if now.duration_since(self.window_start) >= Duration::from_secs(1) {
                self.window_start = now;
                self.window_lines = 0;
                self.flood_reported = false;
            }
            self.window_lines += 1;
            if self.window_lines > self.cfg.max_lines_per_s {
                if !self.flood_reported {
                    self.flood_reported = true;
                    let m = format!(
                        "input flood: more than {} lines/s, dropping input for the rest of this second",
                        self.cfg.max_lines_per_s
                    );
                    out.push(self.error(&m));
                } else {
                    self.errors += 1;
                }
                continue;
            }
            match ev {
                LineEvent::TooLong { discarded } => {
                    let m = format!(
                        "line of {discarded} bytes is longer than {} and was ignored",
                        self.cfg.max_line
                    );
                    out.push(self.error(&m));
                }
                LineEvent::Garbage { discarded } => {
                    let m = format!(
                        "{discarded} bytes of non-text input ignored (check the baud rate: 8N1)"
                    );
                    out.push(self.error(&m));
                }
                LineEvent::Line(l) => {
                    if self.service_mode(now) {
                        self.service_until = Some(now + self.cfg.service_idle);
                    }
                    match command::parse(&l) {
                        Ok(None) => {}
                        Ok(Some(c)) => out.extend(self.execute(c, unit, now)),
                        Err(e) => out.push(self.error(&e.0)),
                    }
                }
            }
        }
        out
    }

    fn execute(&mut self, c: Command, unit: &mut dyn Unit, now: Instant) -> Vec<String> {
        if c.privileged() && !self.service_mode(now) {
            return vec![self.error(
                "this command changes the unit: enter service mode first with `unlock CODE`",
            )];
        }
        let r = match c {
            Command::Help(None) => {
                let mut s = String::from("commands ([service] = needs `unlock CODE`):\n");
                for (_, u, d) in USAGE {
                    s.push_str(&format!("  {u:<52} {d}\n"));
                }
                let list: Vec<_> = USAGE
                    .iter()
                    .map(|(c, u, d)| json!({"command": c, "usage": u, "about": d}))
                    .collect();
                self.ok_text("help", s, json!({"commands": list}))
            }
            Command::Help(Some(cmd)) => match USAGE.iter().find(|(c, _, _)| *c == cmd) {
                Some((c, u, d)) => self.ok_text(
                    "help",
                    format!("{u}\n  {d}"),
                    json!({"command": c, "usage": u, "about": d}),
                ),
                None => self.error(&format!("no command `{cmd}`; type `help`")),
            },
            Command::Status => self.status(&unit.snapshot()),
            Command::Nav => self.nav(&unit.snapshot()),
            Command::Stream(k, r) => {
                self.stream = Some((k, Periodic::new(r, now)));
                self.ok_text(
                    "stream",
                    format!("streaming {k:?} at {r} Hz (`stream off` to stop)").to_lowercase(),
                    json!({"stream": format!("{k:?}").to_lowercase(), "rate_hz": r}),
                )
            }
            Command::StreamOff => {
                self.stream = None;
                self.ok_text("stream", "stream off".into(), json!({"stream": "off"}))
            }
            Command::Estimators => self.estimators(&unit.snapshot()),
            Command::Select(id) => match unit.select(Some(&id)) {
                Ok(m) => self.ok_text("select", m.clone(), json!({"message": m})),
                Err(e) => self.error(&e.to_string()),
            },
            Command::SelectAuto => match unit.select(None) {
                Ok(m) => self.ok_text("select", m.clone(), json!({"message": m})),
                Err(e) => self.error(&e.to_string()),
            },
            Command::ParamGet(id, name) => match unit.param_get(&id, name.as_deref()) {
                Ok(ps) => {
                    let s = ps
                        .iter()
                        .map(|(k, v)| format!("{id}.{k} = {v}"))
                        .collect::<Vec<_>>()
                        .join("\n");
                    let m: serde_json::Map<String, Value> =
                        ps.into_iter().map(|(k, v)| (k, Value::String(v))).collect();
                    self.ok_text("param", s, json!({"estimator": id, "params": m}))
                }
                Err(e) => self.error(&e.to_string()),
            },
            Command::ParamSet(id, name, val) => match unit.param_set(&id, &name, &val) {
                Ok(m) => self.ok_text("param", m.clone(), json!({"message": m})),
                Err(e) => self.error(&e.to_string()),
            },
            Command::Reset(id) => match unit.reset(&id) {
                Ok(m) => self.ok_text("reset", m.clone(), json!({"message": m})),
                Err(e) => self.error(&e.to_string()),
            },
            Command::CalShow => {
                let c = unit.calibration();
                let s = if c.is_empty() {
                    "no calibration loaded".to_string()
                } else {
                    c.iter()
                        .map(|(k, v)| format!("{k} = {v}"))
                        .collect::<Vec<_>>()
                        .join("\n")
                };
                let m: serde_json::Map<String, Value> =
                    c.into_iter().map(|(k, v)| (k, Value::String(v))).collect();
                self.ok_text("cal", s, json!({"calibration": m}))
            }
            Command::CalLoad(f) => match unit.cal_load(&f) {
                Ok(m) => self.ok_text("cal", m.clone(), json!({"message": m})),
                Err(e) => self.error(&e.to_string()),
            },
            Command::CalCapture(kind, secs, f) => match unit.cal_capture_start(kind, secs, &f) {
                Ok(()) => {
                    self.capture_running = true;
                    self.capture_report = Some(Periodic::new(0.2, now + Duration::from_secs(5)));
                    self.ok_text(
                        "cal",
                        format!(
                            "capturing {} for {secs} s into {f}; {}",
                            kind.as_str(),
                            capture_hint(kind)
                        ),
                        json!({"capture": kind.as_str(), "seconds": secs, "file": f}),
                    )
                }
                Err(e) => self.error(&e.to_string()),
            },
            Command::Version => {
                let v = self.cfg.version.clone();
                self.ok_text(
                    "version",
                    format!("uavnav {v} (schema {})", common::wire::SCHEMA_VERSION),
                    json!({"version": v, "schema": common::wire::SCHEMA_VERSION}),
                )
            }
            Command::SetFormat(f) => {
                self.format = f;
                let name = if f == Format::Json { "json" } else { "human" };
                self.ok_text("format", format!("format {name}"), json!({"format": name}))
            }
            Command::Nmea(Some(r)) => match self.cfg.nmea.check_rate(r, self.cfg.baud) {
                Err(e) => self.error(&e),
                Ok(()) => {
                    self.nmea = Some(NmeaStream::new(
                        r,
                        self.cfg.nmea.clone(),
                        self.cfg.stale_after_s,
                        now,
                    ));
                    self.stream = None;
                    let names: Vec<_> = self.cfg.nmea.sentences.iter().map(|s| s.name()).collect();
                    self.ok_text(
                        "nmea",
                        format!(
                            "NMEA output at {r} Hz: {} (`nmea off` to stop)",
                            names.join(",")
                        ),
                        json!({"nmea": "on", "rate_hz": r, "sentences": names}),
                    )
                }
            },
            Command::Nmea(None) => {
                self.nmea = None;
                self.ok_text("nmea", "NMEA output off".into(), json!({"nmea": "off"}))
            }
            Command::Unlock(code) => {
                if self.unlock_blocked_until.is_some_and(|t| now < t) {
                    self.error("too many wrong codes: `unlock` is blocked for a minute")
                } else if code == self.cfg.service_code {
                    self.failed_unlocks = 0;
                    self.service_until = Some(now + self.cfg.service_idle);
                    self.ok_text(
                        "service",
                        format!(
                            "service mode on (ends after {} s idle or `lock`)",
                            self.cfg.service_idle.as_secs()
                        ),
                        json!({"service": true}),
                    )
                } else {
                    self.failed_unlocks += 1;
                    if self.failed_unlocks >= 3 {
                        self.failed_unlocks = 0;
                        self.unlock_blocked_until = Some(now + Duration::from_secs(60));
                    }
                    self.error("wrong service code")
                }
            }
            Command::Lock => {
                self.service_until = None;
                self.ok_text(
                    "service",
                    "service mode off".into(),
                    json!({"service": false}),
                )
            }
        };
        vec![r]
    }

    /// Periodic output; call often (every few ms).
    pub fn tick(&mut self, unit: &mut dyn Unit, now: Instant) -> Vec<String> {
        let mut out = Vec::new();
        if let Some(n) = self.nmea.as_mut() {
            out.extend(n.poll(unit, now));
        }
        let due = self
            .stream
            .as_mut()
            .and_then(|(k, p)| p.due(now).then_some(*k));
        if let Some(k) = due {
            let snap = unit.snapshot();
            out.push(match k {
                StreamKind::Nav => self.nav(&snap),
                StreamKind::Raw => self.raw(&snap),
                StreamKind::Health => self.health(&snap),
            });
        }
        if self.capture_running {
            match unit.cal_capture_poll() {
                Some(Ok(CaptureProgress::Done(r))) => {
                    self.capture_running = false;
                    self.capture_report = None;
                    let human = format!(
                        "capture {} done: {:.1} s into {} (imu {}, mag {}, baro {}, gnss {} samples); coverage: {}",
                        r.kind, r.seconds, r.file, r.samples[0], r.samples[1], r.samples[2], r.samples[3],
                        coverage_text(r.kind, &r.coverage)
                    );
                    let v = serde_json::to_value(&r).unwrap_or(Value::Null);
                    out.push(self.ok_text("capture", human, json!({"report": v})));
                }
                Some(Ok(CaptureProgress::Running(frac, cov)))
                    if self.capture_report.as_mut().is_some_and(|p| p.due(now)) =>
                {
                    let human = format!(
                        "capture {:.0} % — {}",
                        frac * 100.0,
                        coverage_text("", &cov)
                    );
                    let v = serde_json::to_value(cov).unwrap_or(Value::Null);
                    out.push(self.ok_text(
                        "capture_progress",
                        human,
                        json!({"fraction": frac, "coverage": v}),
                    ));
                }
                Some(Ok(CaptureProgress::Running(..))) => {}
                Some(Err(e)) => {
                    self.capture_running = false;
                    out.push(self.error(&format!("capture failed: {e}")));
                }
                None => {}
            }
        }
        out
    }

    fn nav_line(&self, n: &NavState, age: f64, msl: Option<f64>) -> String {
        let stale = if age > self.cfg.stale_after_s {
            format!(" STALE {age:.1}s")
        } else {
            String::new()
        };
        format!(
            "nav {} [{}] {:?}{stale} t={:.3}s att r{:+.2} p{:+.2} y{:06.2} deg  pos {:.7} {:.7} h{:.1}m ellipsoid{}  vel N{:+.2} E{:+.2} D{:+.2} m/s  1σ pos {:.1}m vel {:.2}m/s att {:.2}deg",
            n.estimator_id, n.variant, n.status, n.t_us as f64 * 1e-6,
            n.roll_deg, n.pitch_deg, n.yaw_deg, n.lat_deg, n.lon_deg, n.height_m,
            msl.map_or(String::new(), |m| format!(" ({m:.1}m MSL)")),
            n.vel_ned_mps[0], n.vel_ned_mps[1], n.vel_ned_mps[2],
            (n.sigma.pos_ned_m[0].powi(2) + n.sigma.pos_ned_m[1].powi(2)).sqrt(),
            n.sigma.vel_ned_mps[0].max(n.sigma.vel_ned_mps[1]),
            n.sigma.att_rad[0].max(n.sigma.att_rad[1]).to_degrees()
        )
    }

    fn nav(&mut self, s: &Snapshot) -> String {
        match &s.selected {
            None => self.error("no navigation solution received (are the estimators running?)"),
            Some((sel, age)) => {
                let n = &sel.nav;
                let stale = *age > self.cfg.stale_after_s;
                // MSL through the geoid separation of the last fix (ellipsoid − MSL).
                let msl = s.last_gnss.as_ref().and_then(|(g, _)| {
                    g.height_msl_m
                        .map(|m| n.height_m - (g.height_ellipsoid_m - m))
                });
                let v = json!({
                    "estimator": n.estimator_id.as_str(), "variant": n.variant.as_str(),
                    "status": format!("{:?}", n.status), "stale": stale, "age_s": age,
                    "t_us": n.t_us, "roll_deg": n.roll_deg, "pitch_deg": n.pitch_deg, "yaw_deg": n.yaw_deg,
                    "lat_deg": n.lat_deg, "lon_deg": n.lon_deg, "h_m": n.height_m,
                    "height_ellipsoid_m": n.height_m, "height_msl_m": msl,
                    "vel_ned_mps": n.vel_ned_mps, "sigma_pos_ned_m": n.sigma.pos_ned_m,
                    "sigma_vel_ned_mps": n.sigma.vel_ned_mps, "sigma_att_rad": n.sigma.att_rad,
                    "flags": n.flags.0, "switches": sel.switches, "manual": sel.manual,
                });
                let h = self.nav_line(n, *age, msl);
                self.ok_text("nav", h, v)
            }
        }
    }

    fn status(&mut self, s: &Snapshot) -> String {
        let mut h = String::new();
        let alive = s.nodes.iter().filter(|n| n.alive).count();
        h.push_str(&format!(
            "processes: {alive} alive of {} known\n",
            s.nodes.len()
        ));
        for n in &s.nodes {
            h.push_str(&format!(
                "  {:<16} {:<10} {:<9} heartbeat {}s{}{}\n",
                n.name,
                n.role.map_or("-".into(), |r| format!("{r:?}")),
                if n.alive {
                    n.state.map_or("alive".into(), |x| format!("{x:?}"))
                } else {
                    "GONE".into()
                },
                fmt_opt(n.heartbeat_age_s, 2),
                if n.msgs_rejected > 0 {
                    format!(" rejected {}", n.msgs_rejected)
                } else {
                    String::new()
                },
                n.link.map_or(String::new(), |l| format!(
                    " link ok {} cksum {} lost {} resync {} reopen {}",
                    l.frames_ok, l.checksum_errors, l.lost_frames, l.resyncs, l.reconnects
                )),
            ));
        }
        let (sel_id, align) = match &s.selected {
            Some((sel, age)) => (
                format!(
                    "{} ({}, {:?}{})",
                    sel.nav.estimator_id,
                    sel.nav.variant,
                    sel.nav.status,
                    if *age > self.cfg.stale_after_s {
                        format!(", STALE {age:.1}s")
                    } else {
                        String::new()
                    }
                ),
                alignment(&sel.nav),
            ),
            None => ("none".into(), "unknown"),
        };
        h.push_str(&format!("selected: {sel_id}; alignment: {align}\n"));
        match &s.last_gnss {
            Some((g, age)) => h.push_str(&format!(
                "gnss: {:?} {} sats hdop {} pdop {} hacc {} m, {:.1} s ago\n",
                g.fix,
                g.num_sv,
                fmt_opt(g.hdop, 1),
                fmt_opt(g.pdop, 1),
                fmt_opt(g.hacc_m, 1),
                age
            )),
            None => h.push_str("gnss: no fix received\n"),
        }
        let r = &s.rates;
        h.push_str(&format!(
            "rates: imu {:.1} Hz, mag {:.1} Hz, baro {:.1} Hz, gnss {:.1} Hz\n",
            r.imu_hz, r.mag_hz, r.baro_hz, r.gnss_hz
        ));
        match &s.vibration {
            Some(v) => h.push_str(&format!(
                "vibration: accel rms {:.2} {:.2} {:.2} m/s² peak {:.1} m/s², gyro rms {:.3} {:.3} {:.3} rad/s, clips accel {} gyro {}\n",
                v.accel_rms_mps2[0], v.accel_rms_mps2[1], v.accel_rms_mps2[2], v.accel_peak_mps2,
                v.gyro_rms_rad_s[0], v.gyro_rms_rad_s[1], v.gyro_rms_rad_s[2], v.accel_clip_count, v.gyro_clip_count
            )),
            None => h.push_str("vibration: no metrics published\n"),
        }
        h.push_str(&format!(
            "console: {} bad payloads received, {} input errors",
            s.bad_payloads, self.errors
        ));
        let v = json!({
            "nodes": s.nodes,
            "selected": s.selected.as_ref().map(|(x, age)| json!({"id": x.nav.estimator_id.as_str(), "variant": x.nav.variant.as_str(), "status": format!("{:?}", x.nav.status), "age_s": age})),
            "alignment": align,
            "gnss": s.last_gnss.as_ref().map(|(g, age)| json!({"fix": format!("{:?}", g.fix), "num_sv": g.num_sv, "hdop": g.hdop, "pdop": g.pdop, "hacc_m": g.hacc_m, "age_s": age})),
            "rates": s.rates,
            "vibration": s.vibration.map(|v| json!({"accel_rms_mps2": v.accel_rms_mps2, "gyro_rms_rad_s": v.gyro_rms_rad_s, "accel_peak_mps2": v.accel_peak_mps2, "accel_clip_count": v.accel_clip_count, "gyro_clip_count": v.gyro_clip_count})),
            "bad_payloads": s.bad_payloads, "input_errors": self.errors,
        });
        self.ok_text("status", h, v)
    }

    fn estimators(&mut self, s: &Snapshot) -> String {
        if s.estimators.is_empty() {
            return self.error("no estimator is publishing");
        }
        let sel = s.selected.as_ref().map(|x| x.0.nav.estimator_id.clone());
        let mut h = String::new();
        let mut list = Vec::new();
        for (n, age) in &s.estimators {
            let t = &n.test_ratios;
            let mark = if sel.as_ref() == Some(&n.estimator_id) {
                '*'
            } else {
                ' '
            };
            h.push_str(&format!(
                "{mark} {:<16} {:<7} {:<9} age {:.2}s  test ratios pos {} vel {} hgt {} hdg {} mag {}  resets {}  rejected {}\n",
                n.estimator_id, n.variant, format!("{:?}", n.status), age,
                fmt_opt(t.gnss_pos.map(f64::from), 2), fmt_opt(t.gnss_vel.map(f64::from), 2),
                fmt_opt(t.height.map(f64::from), 2), fmt_opt(t.heading.map(f64::from), 2),
                fmt_opt(t.mag.map(f64::from), 2),
                n.resets.reinit + n.resets.attitude + n.resets.pos_ne + n.resets.vel_ne, n.rejected_inputs
            ));
            list.push(json!({
                "id": n.estimator_id.as_str(), "variant": n.variant.as_str(), "selected": mark == '*',
                "status": format!("{:?}", n.status), "age_s": age,
                "test_ratios": {"gnss_pos": t.gnss_pos, "gnss_vel": t.gnss_vel, "height": t.height, "heading": t.heading, "mag": t.mag},
                "resets": {"attitude": n.resets.attitude, "vel_ne": n.resets.vel_ne, "pos_ne": n.resets.pos_ne, "reinit": n.resets.reinit},
                "rejected_inputs": n.rejected_inputs,
            }));
        }
        h.push_str("(* = selected)");
        self.ok_text("estimators", h, json!({"estimators": list}))
    }

    fn raw(&mut self, s: &Snapshot) -> String {
        let mut h = format!(
            "raw rates imu {:.1} mag {:.1} baro {:.1} gnss {:.1} Hz",
            s.rates.imu_hz, s.rates.mag_hz, s.rates.baro_hz, s.rates.gnss_hz
        );
        let mut v = json!({"rates": s.rates});
        if let Some(i) = &s.last_imu {
            let (g, a) = i.rate_and_force();
            h.push_str(&format!(
                "  gyro {:+.4} {:+.4} {:+.4} rad/s  accel {:+.3} {:+.3} {:+.3} m/s²",
                g[0], g[1], g[2], a[0], a[1], a[2]
            ));
            v["imu"] = json!({"t_us": i.t_us, "gyro_rad_s": g, "accel_mps2": a, "clip": i.clip.0});
        }
        if let Some(m) = &s.last_mag {
            h.push_str(&format!(
                "  mag {:+.1} {:+.1} {:+.1} µT",
                m.field_ut[0], m.field_ut[1], m.field_ut[2]
            ));
            v["mag"] = json!({"t_us": m.t_us, "field_ut": m.field_ut});
        }
        if let Some(b) = &s.last_baro {
            h.push_str(&format!("  baro {:.1} Pa", b.pressure_pa));
            v["baro"] = json!({"t_us": b.t_us, "pressure_pa": b.pressure_pa, "temp_c": b.temp_c});
        }
        self.ok_text("raw", h, v)
    }

    fn health(&mut self, s: &Snapshot) -> String {
        let h = s
            .nodes
            .iter()
            .map(|n| {
                format!(
                    "{}={}",
                    n.name,
                    if n.alive {
                        n.state.map_or("alive".into(), |x| format!("{x:?}"))
                    } else {
                        "GONE".into()
                    }
                )
            })
            .collect::<Vec<_>>()
            .join(" ");
        let h = if h.is_empty() {
            "health: no nodes heard".into()
        } else {
            format!("health {h}")
        };
        self.ok_text("health", h, json!({"nodes": s.nodes}))
    }
}

fn alignment(n: &NavState) -> &'static str {
    if n.status == SolutionStatus::Invalid {
        "not aligned"
    } else if !n.flags.has(NavFlags::ALIGNED) || n.status == SolutionStatus::Aligning {
        "aligning"
    } else if !n.flags.has(NavFlags::HEADING_VALID) {
        "levelled, heading not yet valid"
    } else {
        "aligned"
    }
}

fn capture_hint(k: CaptureKind) -> &'static str {
    match k {
        CaptureKind::Static => "keep the unit still",
        CaptureKind::Accel => {
            "hold at least nine orientations (all six faces) still for a few seconds each"
        }
        CaptureKind::Gyro => "rotate a full turn or more about each axis",
        CaptureKind::Mag => "rotate the unit through all orientations, away from metal",
    }
}

fn coverage_text(kind: &str, c: &crate::coverage::Coverage) -> String {
    let mut s = match kind {
        "static" => format!(
            "{:.0} s, accel σ {:.3} m/s², gyro σ {:.4} rad/s",
            c.seconds, c.accel_std_mps2, c.gyro_std_rad_s
        ),
        "accel" => format!(
            "{} orientations, {} of 6 axis directions",
            c.orientations, c.axis_directions
        ),
        "gyro" => format!(
            "rotation x {:.0}° y {:.0}° z {:.0}°",
            c.rotation_deg[0], c.rotation_deg[1], c.rotation_deg[2]
        ),
        "mag" => format!("{:.0} % of the sphere", c.sphere_fraction * 100.0),
        _ => format!(
            "{:.0} s, {} orientations, rotation {:.0}/{:.0}/{:.0}°, sphere {:.0} %",
            c.seconds,
            c.orientations,
            c.rotation_deg[0],
            c.rotation_deg[1],
            c.rotation_deg[2],
            c.sphere_fraction * 100.0
        ),
    };
    if !kind.is_empty() {
        s.push_str(if c.sufficient {
            " (sufficient)"
        } else {
            " (NOT sufficient for calibration)"
        });
    }
    s
}
