//! The gateway core: inputs with arrival times in, MAVLink messages (with the role of the
//! links they go to) out. No I/O and no clock of its own: every call gets `now_us`, a
//! monotonic time in µs that is also our "time since boot" in the messages.
//!
//! ## Staleness (as the CAN gateway)
//!
//! | navigation age | ground station | autopilot |
//! |---|---|---|
//! | ≤ `nav_stale_ms` | everything | `GPS_INPUT`, `ODOMETRY` (while the solution vouches for position) |
//! | ≤ `nav_timeout_ms` | everything, `EKF_STATUS_REPORT` flags cleared, `STATUSTEXT` warning | `GPS_INPUT` with `fix_type` 1 (`GPS_FIX_TYPE_NO_FIX`) and every field ignored; no `ODOMETRY` |
//! | older, or invalid for longer than `nav_timeout_ms` | navigation messages stop; `EKF_STATUS_REPORT` with flags 0; `HEARTBEAT` `MAV_STATE_EMERGENCY`; `STATUSTEXT` critical, repeated every `alarm_repeat_ms` | nothing but `HEARTBEAT` and the `STATUSTEXT` |
//!
//! A solution that is invalid (or only aligning) is never given to the autopilot as a fix.

use common::geo::{quat_to_dcm, LocalNed};
use common::msg::{
    FixType, GnssFix, NavFlags, NavState, SelectReason, SelectedNav, SolutionStatus, Validate,
};
use mavlink::dialects::ardupilotmega::{self as apm, MavMessage};
use serde::Serialize;

use crate::config::{Config, ConfigError, OdometryFrame};

/// Which links a message goes to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// Ground-station links.
    Gcs,
    /// Autopilot links.
    Autopilot,
    /// Every link.
    All,
}

/// The scheduled messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
pub enum Kind {
    /// `HEARTBEAT`.
    Heartbeat,
    /// `ATTITUDE`.
    Attitude,
    /// `ATTITUDE_QUATERNION`.
    AttitudeQuaternion,
    /// `GLOBAL_POSITION_INT`.
    GlobalPositionInt,
    /// `GPS_RAW_INT`.
    GpsRawInt,
    /// `EKF_STATUS_REPORT`.
    EkfStatusReport,
    /// `NAMED_VALUE_FLOAT`.
    NamedValueFloat,
    /// `GPS_INPUT`.
    GpsInput,
    /// `ODOMETRY`.
    Odometry,
}

impl Kind {
    fn role(self) -> Role {
        match self {
            Kind::Heartbeat => Role::All,
            Kind::GpsInput | Kind::Odometry => Role::Autopilot,
            _ => Role::Gcs,
        }
    }
}

#[derive(Debug, Clone)]
struct Entry {
    kind: Kind,
    interval_us: u64,
    next_due_us: u64,
    sent: u64,
}

/// State of the navigation input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum NavInput {
    /// Nothing received yet.
    NoData,
    /// Fresh.
    Fresh,
    /// Older than the stale time.
    Stale,
    /// Older than the timeout, or invalid for longer: navigation output stopped.
    Lost,
}

/// Counters.
#[derive(Debug, Clone, Default, Serialize, PartialEq, Eq)]
pub struct Stats {
    /// Messages produced.
    pub messages: u64,
    /// Navigation states accepted.
    pub nav_in: u64,
    /// GNSS fixes accepted.
    pub gnss_in: u64,
    /// Inputs refused (failed validation).
    pub rejected_inputs: u64,
    /// Scheduled messages not sent because the navigation was lost (or absent).
    pub suppressed: u64,
    /// Transmissions skipped because the scheduler was called more than an interval late.
    pub late_skips: u64,
    /// `STATUSTEXT`s sent.
    pub statustexts: u64,
    /// Selected-source switches seen.
    pub switches: u64,
}

/// The gateway.
#[derive(Debug, Clone)]
pub struct Gateway {
    cfg: Config,
    entries: Vec<Entry>,
    nav: Option<SelectedNav>,
    nav_at_us: Option<u64>,
    invalid_since_us: Option<u64>,
    gnss: Option<GnssFix>,
    gnss_at_us: Option<u64>,
    origin: Option<LocalNed>,
    home_h_m: Option<f64>,
    state: NavInput,
    last_alarm_us: u64,
    last_status: Option<SolutionStatus>,
    told_ellipsoidal: bool,
    /// Counters.
    pub stats: Stats,
}

/// `STATUSTEXT` of `severity` with `text` (cut to 50 bytes at a character boundary).
pub fn statustext(severity: apm::MavSeverity, text: &str) -> MavMessage {
    let mut t = text;
    while t.len() > 50 {
        let mut end = 50;
        while !t.is_char_boundary(end) {
            end -= 1;
        }
        t = &t[..end];
    }
    MavMessage::STATUSTEXT(apm::STATUSTEXT_DATA {
        severity,
        text: t.into(),
        id: 0,
        chunk_seq: 0,
    })
}

fn e7(deg: f64) -> i32 {
    (deg * 1e7).round().clamp(i32::MIN as f64, i32::MAX as f64) as i32
}
fn sat_u16(v: f64) -> u16 {
    v.round().clamp(0.0, 65534.0) as u16
}
fn sat_i16(v: f64) -> i16 {
    v.round().clamp(i16::MIN as f64, i16::MAX as f64) as i16
}
fn sat_i32(v: f64) -> i32 {
    v.round().clamp(i32::MIN as f64, i32::MAX as f64) as i32
}
fn sat_u32(v: f64) -> u32 {
    v.round().clamp(0.0, u32::MAX as f64) as u32
}

/// Index of element (i, j), i ≤ j, of a 6×6 matrix's upper triangle stored row by row
/// (the MAVLink covariance layout).
pub fn ut_index(i: usize, j: usize) -> usize {
    i * 6 - i * i.saturating_sub(1) / 2 + (j - i)
}

/// Test ratio → the `EKF_STATUS_REPORT` "variance": ArduPilot sends the square root of
/// its normalised innovation test ratio (innovation² / (gate² · variance)), so 1 is the
/// gate; our ratios are defined the same way.
fn ekf_ratio(r: Option<f32>) -> f32 {
    r.map_or(0.0, |v| v.max(0.0).sqrt())
}

impl Gateway {
    /// A gateway with `cfg` whose schedule starts at `start_us`.
    pub fn new(cfg: Config, start_us: u64) -> Result<Self, ConfigError> {
        cfg.check()?;
        let r = cfg.rates_hz;
        let mut entries = Vec::new();
        for (kind, hz) in [
            (Kind::Heartbeat, r.heartbeat),
            (Kind::Attitude, r.attitude),
            (Kind::AttitudeQuaternion, r.attitude_quaternion),
            (Kind::GlobalPositionInt, r.global_position_int),
            (Kind::GpsRawInt, r.gps_raw_int),
            (Kind::EkfStatusReport, r.ekf_status_report),
            (Kind::NamedValueFloat, r.named_value_float),
            (Kind::GpsInput, r.gps_input),
            (Kind::Odometry, r.odometry),
        ] {
            if hz > 0.0 {
                entries.push(Entry {
                    kind,
                    interval_us: (1e6 / hz).round() as u64,
                    next_due_us: start_us,
                    sent: 0,
                });
            }
        }
        Ok(Self {
            cfg,
            entries,
            nav: None,
            nav_at_us: None,
            invalid_since_us: None,
            gnss: None,
            gnss_at_us: None,
            origin: None,
            home_h_m: None,
            state: NavInput::NoData,
            last_alarm_us: 0,
            last_status: None,
            told_ellipsoidal: false,
            stats: Stats::default(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &Config {
        &self.cfg
    }

    /// Messages sent per kind.
    pub fn sent(&self) -> Vec<(Kind, u64)> {
        self.entries.iter().map(|e| (e.kind, e.sent)).collect()
    }

    /// The navigation input's state (as of the last [`Gateway::poll`]).
    pub fn nav_state(&self) -> NavInput {
        self.state
    }

    /// Estimator id of the latest solution.
    pub fn selected(&self) -> Option<&str> {
        self.nav.as_ref().map(|n| n.nav.estimator_id.as_str())
    }

    /// A selected solution arrived at `now_us`; switches and status changes are announced
    /// in `out` as `STATUSTEXT`s. Invalid (non-finite) states are refused and counted.
    pub fn on_selected(&mut self, s: &SelectedNav, now_us: u64, out: &mut Vec<(Role, MavMessage)>) {
        if s.nav.validate().is_err() {
            self.stats.rejected_inputs += 1;
            return;
        }
        let switched = self.nav.as_ref().is_some_and(|prev| {
            prev.nav.estimator_id != s.nav.estimator_id || s.switches > prev.switches
        });
        {
            if switched {
                self.stats.switches += 1;
                let why = match s.reason {
                    SelectReason::Initial => "initial",
                    SelectReason::Better => "better",
                    SelectReason::SourceLost => "source lost",
                    SelectReason::SourceTimeout => "source timeout",
                    SelectReason::SourceInvalid => "source invalid",
                    SelectReason::Manual => "manual",
                };
                self.text(
                    apm::MavSeverity::MAV_SEVERITY_NOTICE,
                    &format!("uavnav: selected {} ({why})", s.nav.estimator_id),
                    out,
                );
            }
        }
        if self.last_status != Some(s.nav.status) {
            if self.last_status.is_some() {
                let (sev, what) = match s.nav.status {
                    SolutionStatus::Valid => (apm::MavSeverity::MAV_SEVERITY_INFO, "valid"),
                    SolutionStatus::Degraded => {
                        (apm::MavSeverity::MAV_SEVERITY_WARNING, "degraded")
                    }
                    SolutionStatus::Aligning => {
                        (apm::MavSeverity::MAV_SEVERITY_WARNING, "aligning")
                    }
                    SolutionStatus::Invalid => (apm::MavSeverity::MAV_SEVERITY_ERROR, "invalid"),
                };
                self.text(sev, &format!("uavnav: solution {what}"), out);
            }
            self.last_status = Some(s.nav.status);
        }
        if s.nav.status == SolutionStatus::Invalid {
            self.invalid_since_us.get_or_insert(now_us);
        } else {
            self.invalid_since_us = None;
        }
        let n = &s.nav;
        if n.flags
            .has(NavFlags::POSITION_VALID | NavFlags::HEIGHT_VALID)
        {
            self.origin
                .get_or_insert_with(|| LocalNed::new(n.lat_deg, n.lon_deg, n.height_m));
            self.home_h_m.get_or_insert(n.height_m);
        }
        self.stats.nav_in += 1;
        self.nav = Some(s.clone());
        self.nav_at_us = Some(now_us);
    }

    /// A GNSS fix arrived (`GPS_RAW_INT`, the geoid separation, UTC and DOPs).
    pub fn on_gnss(&mut self, g: &GnssFix, now_us: u64) {
        if g.validate().is_err() {
            self.stats.rejected_inputs += 1;
            return;
        }
        self.stats.gnss_in += 1;
        self.gnss = Some(*g);
        self.gnss_at_us = Some(now_us);
    }

    fn text(&mut self, sev: apm::MavSeverity, t: &str, out: &mut Vec<(Role, MavMessage)>) {
        tracing::info!("STATUSTEXT {sev:?}: {t}");
        out.push((Role::All, statustext(sev, t)));
        self.stats.statustexts += 1;
        self.stats.messages += 1;
    }

    fn gnss_fresh(&self, now_us: u64) -> Option<&GnssFix> {
        let at = self.gnss_at_us?;
        (now_us.saturating_sub(at) <= u64::from(self.cfg.gnss_timeout_ms) * 1000)
            .then_some(self.gnss.as_ref()?)
    }

    /// Geoid separation (ellipsoid − MSL), m, from the latest fix that had both heights.
    fn geoid_sep(&self) -> Option<f64> {
        let g = self.gnss.as_ref()?;
        Some(g.height_ellipsoid_m - g.height_msl_m?)
    }

    fn classify(&self, now_us: u64) -> NavInput {
        let Some(at) = self.nav_at_us else {
            return NavInput::NoData;
        };
        let age = now_us.saturating_sub(at);
        let timeout = u64::from(self.cfg.nav_timeout_ms) * 1000;
        if age > timeout
            || self
                .invalid_since_us
                .is_some_and(|t| now_us.saturating_sub(t) > timeout)
        {
            NavInput::Lost
        } else if age > u64::from(self.cfg.nav_stale_ms) * 1000 {
            NavInput::Stale
        } else {
            NavInput::Fresh
        }
    }

    fn update_state(&mut self, now_us: u64, out: &mut Vec<(Role, MavMessage)>) {
        let s = self.classify(now_us);
        let repeat = u64::from(self.cfg.alarm_repeat_ms) * 1000;
        match (self.state, s) {
            (NavInput::Lost, NavInput::Lost)
                if now_us.saturating_sub(self.last_alarm_us) >= repeat =>
            {
                self.last_alarm_us = now_us;
                self.text(
                    apm::MavSeverity::MAV_SEVERITY_CRITICAL,
                    "uavnav: navigation lost, output stopped",
                    out,
                );
            }
            (a, b) if a == b => {}
            (_, NavInput::Lost) => {
                self.last_alarm_us = now_us;
                self.text(
                    apm::MavSeverity::MAV_SEVERITY_CRITICAL,
                    "uavnav: navigation lost, output stopped",
                    out,
                );
            }
            (NavInput::Fresh, NavInput::Stale) => self.text(
                apm::MavSeverity::MAV_SEVERITY_WARNING,
                "uavnav: navigation stale",
                out,
            ),
            (NavInput::Lost, NavInput::Fresh | NavInput::Stale) => self.text(
                apm::MavSeverity::MAV_SEVERITY_NOTICE,
                "uavnav: navigation restored",
                out,
            ),
            _ => {}
        }
        self.state = s;
    }

    /// Time of the next scheduled message, µs.
    pub fn next_due_us(&self) -> Option<u64> {
        self.entries.iter().map(|e| e.next_due_us).min()
    }

    /// Emit every message due at `now_us` into `out`.
    pub fn poll(&mut self, now_us: u64, out: &mut Vec<(Role, MavMessage)>) {
        self.update_state(now_us, out);
        for i in 0..self.entries.len() {
            let e = &mut self.entries[i];
            if e.next_due_us > now_us {
                continue;
            }
            e.next_due_us += e.interval_us;
            if e.next_due_us <= now_us {
                // More than an interval late: skip on the message's own grid.
                self.stats.late_skips += 1;
                let k = (now_us - e.next_due_us) / e.interval_us + 1;
                e.next_due_us += k * e.interval_us;
            }
            let kind = e.kind;
            let before = out.len();
            self.build(kind, now_us, out);
            let n = (out.len() - before) as u64;
            if n == 0 {
                self.stats.suppressed += 1;
            } else {
                self.entries[i].sent += 1;
                self.stats.messages += n;
            }
        }
    }

    fn build(&mut self, kind: Kind, now_us: u64, out: &mut Vec<(Role, MavMessage)>) {
        let role = kind.role();
        let boot_ms = (now_us / 1000) as u32;
        if kind == Kind::Heartbeat {
            out.push((role, self.heartbeat()));
            return;
        }
        if kind == Kind::GpsRawInt {
            if let Some(g) = self.gnss_fresh(now_us) {
                out.push((role, gps_raw_int(g, now_us)));
            }
            return;
        }
        let state = self.state;
        let Some(n) = self.nav.as_ref().map(|s| s.nav.clone()) else {
            return;
        };
        let n = &n;
        if state == NavInput::Lost {
            if kind == Kind::EkfStatusReport {
                out.push((role, ekf_status(n, false)));
            }
            return;
        }
        let fresh = state == NavInput::Fresh;
        match kind {
            Kind::Attitude => out.push((
                role,
                MavMessage::ATTITUDE(apm::ATTITUDE_DATA {
                    time_boot_ms: boot_ms,
                    roll: n.roll_deg.to_radians() as f32,
                    pitch: n.pitch_deg.to_radians() as f32,
                    yaw: common::geo::wrap_180(n.yaw_deg).to_radians() as f32,
                    rollspeed: n.rate_body_rad_s[0] as f32,
                    pitchspeed: n.rate_body_rad_s[1] as f32,
                    yawspeed: n.rate_body_rad_s[2] as f32,
                }),
            )),
            Kind::AttitudeQuaternion => out.push((
                role,
                MavMessage::ATTITUDE_QUATERNION(apm::ATTITUDE_QUATERNION_DATA {
                    time_boot_ms: boot_ms,
                    q1: n.quat_nb[0] as f32,
                    q2: n.quat_nb[1] as f32,
                    q3: n.quat_nb[2] as f32,
                    q4: n.quat_nb[3] as f32,
                    rollspeed: n.rate_body_rad_s[0] as f32,
                    pitchspeed: n.rate_body_rad_s[1] as f32,
                    yawspeed: n.rate_body_rad_s[2] as f32,
                    repr_offset_q: [0.0; 4],
                }),
            )),
            Kind::GlobalPositionInt => {
                let (alt_m, ellipsoidal) = match self.geoid_sep() {
                    Some(nsep) => (n.height_m - nsep, false),
                    None => (n.height_m, true),
                };
                let rel = self.home_h_m.map_or(0.0, |h| n.height_m - h);
                let msg = MavMessage::GLOBAL_POSITION_INT(apm::GLOBAL_POSITION_INT_DATA {
                    time_boot_ms: boot_ms,
                    lat: e7(n.lat_deg),
                    lon: e7(n.lon_deg),
                    alt: sat_i32(alt_m * 1000.0),
                    relative_alt: sat_i32(rel * 1000.0),
                    vx: sat_i16(n.vel_ned_mps[0] * 100.0),
                    vy: sat_i16(n.vel_ned_mps[1] * 100.0),
                    vz: sat_i16(n.vel_ned_mps[2] * 100.0),
                    hdg: if n.flags.has(NavFlags::HEADING_VALID) {
                        sat_u16(common::geo::wrap_360(n.yaw_deg) * 100.0) % 36000
                    } else {
                        u16::MAX
                    },
                });
                out.push((role, msg));
                if ellipsoidal && !self.told_ellipsoidal {
                    self.told_ellipsoidal = true;
                    self.text(
                        apm::MavSeverity::MAV_SEVERITY_INFO,
                        "uavnav: altitude is ellipsoidal (no geoid sep.)",
                        out,
                    );
                }
            }
            Kind::EkfStatusReport => out.push((role, ekf_status(n, fresh))),
            Kind::NamedValueFloat => {
                let t = &n.test_ratios;
                for (name, v) in [
                    ("tr_gnss_p", t.gnss_pos),
                    ("tr_gnss_v", t.gnss_vel),
                    ("tr_hgt", t.height),
                    ("tr_hdg", t.heading),
                    ("tr_mag", t.mag),
                ] {
                    if let Some(v) = v {
                        out.push((
                            role,
                            MavMessage::NAMED_VALUE_FLOAT(apm::NAMED_VALUE_FLOAT_DATA {
                                time_boot_ms: boot_ms,
                                value: v,
                                name: name.into(),
                            }),
                        ));
                    }
                }
            }
            Kind::GpsInput => {
                let m = self.gps_input(n, now_us, fresh);
                out.push((role, m));
            }
            Kind::Odometry => {
                if fresh && usable_position(n) {
                    if let Some(m) = self.odometry(n, now_us) {
                        out.push((role, m));
                    }
                }
            }
            Kind::Heartbeat | Kind::GpsRawInt => {}
        }
    }

    fn heartbeat(&self) -> MavMessage {
        use apm::MavState as S;
        let status = match self.state {
            NavInput::NoData => S::MAV_STATE_BOOT,
            NavInput::Lost => S::MAV_STATE_EMERGENCY,
            NavInput::Stale => S::MAV_STATE_CRITICAL,
            NavInput::Fresh => match self.nav.as_ref().map(|n| n.nav.status) {
                Some(SolutionStatus::Valid) => S::MAV_STATE_ACTIVE,
                Some(SolutionStatus::Aligning) => S::MAV_STATE_CALIBRATING,
                _ => S::MAV_STATE_CRITICAL,
            },
        };
        MavMessage::HEARTBEAT(apm::HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: num_enum(self.cfg.mav_type)
                .unwrap_or(apm::MavType::MAV_TYPE_ONBOARD_CONTROLLER),
            autopilot: num_enum(self.cfg.autopilot)
                .unwrap_or(apm::MavAutopilot::MAV_AUTOPILOT_INVALID),
            base_mode: apm::MavModeFlag::empty(),
            system_status: status,
            mavlink_version: 3,
        })
    }

    /// GPS week and ms of week of the solution, from the latest fix's UTC (same sensor
    /// clock), if any.
    fn gps_time(&self, n: &NavState) -> Option<(u16, u32)> {
        let g = self.gnss.as_ref()?;
        let utc = g.utc?;
        let unix_us = utc.unix_us() + (n.t_us as i64 - g.t_us as i64);
        // GPS epoch 1980-01-06 = Unix 315 964 800 s.
        let gps_ms = (unix_us / 1000) - 315_964_800_000 + i64::from(self.cfg.leap_seconds) * 1000;
        if gps_ms < 0 {
            return None;
        }
        let week = gps_ms / 604_800_000;
        Some((u16::try_from(week).ok()?, (gps_ms % 604_800_000) as u32))
    }

    fn gps_input(&self, n: &NavState, now_us: u64, fresh: bool) -> MavMessage {
        use apm::GpsInputIgnoreFlags as I;
        let usable = fresh && usable_position(n);
        if !usable {
            return MavMessage::GPS_INPUT(apm::GPS_INPUT_DATA {
                time_usec: now_us,
                gps_id: self.cfg.gps_id,
                ignore_flags: I::all(),
                fix_type: apm::GpsFixType::GPS_FIX_TYPE_NO_FIX,
                ..Default::default()
            });
        }
        let mut ignore = I::empty();
        let alt = match self.geoid_sep() {
            Some(sep) => (n.height_m - sep) as f32,
            None => {
                ignore |= I::GPS_INPUT_IGNORE_FLAG_ALT;
                0.0
            }
        };
        let g = self.gnss_fresh(now_us);
        let hdop = g.and_then(|g| g.hdop);
        let vdop = g.and_then(|g| g.vdop);
        if hdop.is_none() {
            ignore |= I::GPS_INPUT_IGNORE_FLAG_HDOP;
        }
        if vdop.is_none() {
            ignore |= I::GPS_INPUT_IGNORE_FLAG_VDOP;
        }
        if !n.flags.has(NavFlags::VELOCITY_VALID) {
            ignore |= I::GPS_INPUT_IGNORE_FLAG_VEL_HORIZ
                | I::GPS_INPUT_IGNORE_FLAG_VEL_VERT
                | I::GPS_INPUT_IGNORE_FLAG_SPEED_ACCURACY;
        }
        let s = &n.sigma;
        let (week, week_ms) = self.gps_time(n).unwrap_or((0, 0));
        let fix = if n.flags.has(NavFlags::HEIGHT_VALID) {
            apm::GpsFixType::GPS_FIX_TYPE_3D_FIX
        } else {
            apm::GpsFixType::GPS_FIX_TYPE_2D_FIX
        };
        MavMessage::GPS_INPUT(apm::GPS_INPUT_DATA {
            time_usec: now_us,
            time_week_ms: week_ms,
            lat: e7(n.lat_deg),
            lon: e7(n.lon_deg),
            alt,
            hdop: hdop.unwrap_or(0.0) as f32,
            vdop: vdop.unwrap_or(0.0) as f32,
            vn: n.vel_ned_mps[0] as f32,
            ve: n.vel_ned_mps[1] as f32,
            vd: n.vel_ned_mps[2] as f32,
            speed_accuracy: s.vel_ned_mps[0].hypot(s.vel_ned_mps[1]) as f32,
            horiz_accuracy: s.pos_ned_m[0].hypot(s.pos_ned_m[1]) as f32,
            vert_accuracy: s.pos_ned_m[2] as f32,
            ignore_flags: ignore,
            time_week: week,
            gps_id: self.cfg.gps_id,
            fix_type: fix,
            satellites_visible: g.map_or(0, |g| g.num_sv),
            yaw: if n.flags.has(NavFlags::HEADING_VALID) {
                match sat_u16(common::geo::wrap_360(n.yaw_deg) * 100.0) % 36000 {
                    0 => 36000,
                    y => y,
                }
            } else {
                0
            },
        })
    }

    fn odometry(&self, n: &NavState, now_us: u64) -> Option<MavMessage> {
        let o = self.origin.as_ref()?;
        let p = o.to_ned(n.lat_deg, n.lon_deg, n.height_m);
        let s = &n.sigma;
        let mut pose = [0.0f32; 21];
        for (k, v) in s.pos_ned_m.iter().chain(s.att_rad.iter()).enumerate() {
            pose[ut_index(k, k)] = (v * v) as f32;
        }
        // Body-frame velocity covariance C^T Σ_NED C (C: body → NED), then the rates'.
        let c = quat_to_dcm(n.quat_nb);
        let var = s.vel_ned_mps.map(|v| v * v);
        let mut vel = [0.0f32; 21];
        for i in 0..3 {
            for j in i..3 {
                let mut acc = 0.0;
                for (k, vk) in var.iter().enumerate() {
                    acc += c[k][i] * vk * c[k][j];
                }
                vel[ut_index(i, j)] = acc as f32;
            }
        }
        for (k, b) in s.gyro_bias_rad_s.iter().enumerate() {
            vel[ut_index(3 + k, 3 + k)] = (b * b) as f32;
        }
        let r = &n.resets;
        let resets = r
            .attitude
            .wrapping_add(r.vel_ne)
            .wrapping_add(r.vel_d)
            .wrapping_add(r.pos_ne)
            .wrapping_add(r.pos_d)
            .wrapping_add(r.reinit);
        Some(MavMessage::ODOMETRY(apm::ODOMETRY_DATA {
            time_usec: now_us,
            x: p[0] as f32,
            y: p[1] as f32,
            z: p[2] as f32,
            q: n.quat_nb.map(|v| v as f32),
            vx: n.vel_body_mps[0] as f32,
            vy: n.vel_body_mps[1] as f32,
            vz: n.vel_body_mps[2] as f32,
            rollspeed: n.rate_body_rad_s[0] as f32,
            pitchspeed: n.rate_body_rad_s[1] as f32,
            yawspeed: n.rate_body_rad_s[2] as f32,
            pose_covariance: pose,
            velocity_covariance: vel,
            frame_id: match self.cfg.odometry_frame {
                OdometryFrame::Frd => apm::MavFrame::MAV_FRAME_LOCAL_FRD,
                OdometryFrame::Ned => apm::MavFrame::MAV_FRAME_LOCAL_NED,
            },
            child_frame_id: apm::MavFrame::MAV_FRAME_BODY_FRD,
            reset_counter: (resets & 0xFF) as u8,
            estimator_type: apm::MavEstimatorType::MAV_ESTIMATOR_TYPE_GPS_INS,
            quality: match n.status {
                SolutionStatus::Valid => 100,
                SolutionStatus::Degraded => 50,
                _ => 1,
            },
        }))
    }
}

/// The solution vouches for its horizontal position (valid or degraded, position flag).
fn usable_position(n: &NavState) -> bool {
    matches!(n.status, SolutionStatus::Valid | SolutionStatus::Degraded)
        && n.flags.has(NavFlags::POSITION_VALID)
}

fn num_enum<T: num_traits::FromPrimitive>(v: u8) -> Option<T> {
    T::from_u8(v)
}

/// `EKF_STATUS_REPORT` from a solution; `current` false (stale or lost) clears the flags.
pub fn ekf_status(n: &NavState, current: bool) -> MavMessage {
    use apm::EkfStatusFlags as E;
    let f = n.flags;
    let mut flags = E::empty();
    if current {
        if f.has(NavFlags::ATTITUDE_VALID) {
            flags |= E::EKF_ATTITUDE;
        }
        if f.has(NavFlags::VELOCITY_VALID) {
            flags |= E::EKF_VELOCITY_HORIZ | E::EKF_VELOCITY_VERT;
        }
        if f.has(NavFlags::POSITION_VALID) {
            flags |= E::EKF_POS_HORIZ_REL | E::EKF_POS_HORIZ_ABS;
        }
        if f.has(NavFlags::HEIGHT_VALID) {
            flags |= E::EKF_POS_VERT_ABS;
        }
        if f.has(NavFlags::DEAD_RECKONING) {
            flags |= E::EKF_PRED_POS_HORIZ_REL | E::EKF_PRED_POS_HORIZ_ABS;
        }
        if n.status == SolutionStatus::Invalid && !f.has(NavFlags::ALIGNED) {
            flags |= E::EKF_UNINITIALIZED;
        }
        if f.has(NavFlags::GNSS_REJECTED) {
            flags |= E::EKF_GPS_GLITCHING;
        }
    }
    let t = &n.test_ratios;
    let (v, p, h, c) = if current {
        (
            ekf_ratio(t.gnss_vel),
            ekf_ratio(t.gnss_pos),
            ekf_ratio(t.height),
            ekf_ratio(match (t.mag, t.heading) {
                (Some(a), Some(b)) => Some(a.max(b)),
                (a, b) => a.or(b),
            }),
        )
    } else {
        (0.0, 0.0, 0.0, 0.0)
    };
    MavMessage::EKF_STATUS_REPORT(apm::EKF_STATUS_REPORT_DATA {
        velocity_variance: v,
        pos_horiz_variance: p,
        pos_vert_variance: h,
        compass_variance: c,
        terrain_alt_variance: 0.0,
        flags,
        airspeed_variance: 0.0,
    })
}

/// `GPS_RAW_INT` of a receiver's fix.
pub fn gps_raw_int(g: &GnssFix, now_us: u64) -> MavMessage {
    use apm::GpsFixType as G;
    let fix = match g.fix {
        FixType::NoFix | FixType::DeadReckoning => G::GPS_FIX_TYPE_NO_FIX,
        FixType::Fix2D => G::GPS_FIX_TYPE_2D_FIX,
        FixType::Fix3D => G::GPS_FIX_TYPE_3D_FIX,
        FixType::Dgnss => G::GPS_FIX_TYPE_DGPS,
        FixType::RtkFloat => G::GPS_FIX_TYPE_RTK_FLOAT,
        FixType::RtkFixed => G::GPS_FIX_TYPE_RTK_FIXED,
    };
    let dop = |d: Option<f64>| d.map_or(u16::MAX, |v| sat_u16(v * 100.0));
    let speed = g
        .ground_speed_mps
        .or_else(|| Some(g.vel_n_mps?.hypot(g.vel_e_mps?)));
    let course = g.course_deg.or_else(|| {
        let (n, e) = (g.vel_n_mps?, g.vel_e_mps?);
        Some(common::geo::wrap_360(e.atan2(n).to_degrees()))
    });
    MavMessage::GPS_RAW_INT(apm::GPS_RAW_INT_DATA {
        time_usec: now_us,
        lat: e7(g.lat_deg),
        lon: e7(g.lon_deg),
        alt: sat_i32(g.height_msl_m.unwrap_or(g.height_ellipsoid_m) * 1000.0),
        eph: dop(g.hdop),
        epv: dop(g.vdop),
        vel: speed.map_or(u16::MAX, |s| sat_u16(s * 100.0)),
        cog: course.map_or(u16::MAX, |c| {
            sat_u16(common::geo::wrap_360(c) * 100.0) % 36000
        }),
        fix_type: fix,
        satellites_visible: g.num_sv,
        alt_ellipsoid: sat_i32(g.height_ellipsoid_m * 1000.0),
        h_acc: g.hacc_m.map_or(0, |v| sat_u32(v * 1000.0)),
        v_acc: g.vacc_m.map_or(0, |v| sat_u32(v * 1000.0)),
        vel_acc: g.sacc_mps.map_or(0, |v| sat_u32(v * 1000.0)),
        hdg_acc: 0,
        yaw: 0,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::msg::{name, NavSigma, TestRatios};

    fn sel(status: SolutionStatus) -> SelectedNav {
        SelectedNav {
            nav: NavState {
                estimator_id: name("eskf-a").unwrap(),
                status,
                flags: NavFlags(0x3F),
                quat_nb: [1.0, 0.0, 0.0, 0.0],
                lat_deg: 48.0,
                lon_deg: 11.0,
                height_m: 500.0,
                yaw_deg: 90.0,
                sigma: NavSigma {
                    pos_ned_m: [1.0, 1.0, 2.0],
                    vel_ned_mps: [0.1, 0.1, 0.2],
                    ..Default::default()
                },
                test_ratios: TestRatios {
                    gnss_pos: Some(0.25),
                    ..Default::default()
                },
                ..Default::default()
            },
            ..Default::default()
        }
    }

    fn names(out: &[(Role, MavMessage)]) -> Vec<&'static str> {
        out.iter()
            .map(|(_, m)| mavlink::Message::message_name(m))
            .collect()
    }

    #[test]
    fn upper_triangle_indices() {
        assert_eq!(
            (0..6).map(|k| ut_index(k, k)).collect::<Vec<_>>(),
            [0, 6, 11, 15, 18, 20]
        );
        assert_eq!(ut_index(0, 5), 5);
        assert_eq!(ut_index(1, 2), 7);
    }

    #[test]
    fn rates_staleness_and_alarms() {
        let mut c = Config::default();
        c.rates_hz.odometry = 10.0;
        let mut out = Vec::new();
        // Nothing yet: heartbeats only.
        let mut g = Gateway::new(c.clone(), 0).unwrap();
        g.poll(0, &mut out);
        assert_eq!(names(&out), ["HEARTBEAT"]);
        out.clear();
        let mut g = Gateway::new(c, 0).unwrap();
        let mut t = 0;
        while t < 1_000_000 {
            g.on_selected(&sel(SolutionStatus::Valid), t, &mut out);
            g.poll(t, &mut out);
            t += 10_000;
        }
        let count =
            |out: &[(Role, MavMessage)], n: &str| names(out).iter().filter(|x| **x == n).count();
        assert_eq!(count(&out, "ATTITUDE"), 20);
        assert_eq!(count(&out, "GLOBAL_POSITION_INT"), 10);
        assert_eq!(count(&out, "ODOMETRY"), 10);
        assert_eq!(count(&out, "GPS_INPUT"), 5);
        assert_eq!(count(&out, "EKF_STATUS_REPORT"), 2);
        assert_eq!(count(&out, "NAMED_VALUE_FLOAT"), 2);
        // No GNSS fix given: no GPS_RAW_INT, and the ellipsoidal altitude is announced once.
        assert_eq!(count(&out, "GPS_RAW_INT"), 0);
        assert_eq!(count(&out, "STATUSTEXT"), 1);
        // Input stops at 0.99 s: stale after 1.09 s, lost after 1.99 s.
        while t <= 1_100_000 {
            g.poll(t, &mut out);
            t += 10_000;
        }
        out.clear();
        while t < 1_500_000 {
            g.poll(t, &mut out);
            t += 10_000;
        }
        assert_eq!(g.nav_state(), NavInput::Stale);
        assert_eq!(count(&out, "ODOMETRY"), 0);
        assert!(count(&out, "ATTITUDE") > 0);
        let gi: Vec<_> = out
            .iter()
            .filter_map(|(_, m)| match m {
                MavMessage::GPS_INPUT(d) => Some(d.fix_type),
                _ => None,
            })
            .collect();
        assert!(
            !gi.is_empty()
                && gi
                    .iter()
                    .all(|f| *f == apm::GpsFixType::GPS_FIX_TYPE_NO_FIX)
        );
        out.clear();
        while t < 3_000_000 {
            g.poll(t, &mut out);
            t += 10_000;
        }
        assert_eq!(g.nav_state(), NavInput::Lost);
        let after_lost: Vec<_> = names(&out);
        let lost_at = after_lost.iter().position(|n| *n == "STATUSTEXT").unwrap();
        for n in &after_lost[lost_at..] {
            assert!(
                ["HEARTBEAT", "EKF_STATUS_REPORT", "STATUSTEXT"].contains(n),
                "{n} after the loss"
            );
        }
        if let MavMessage::HEARTBEAT(h) = g.heartbeat() {
            assert_eq!(h.system_status, apm::MavState::MAV_STATE_EMERGENCY);
        }
        // Back: restored.
        out.clear();
        g.on_selected(&sel(SolutionStatus::Valid), t, &mut out);
        g.poll(t, &mut out);
        assert!(out.iter().any(|(_, m)| matches!(m, MavMessage::STATUSTEXT(s) if s.text.to_str().unwrap_or("").contains("restored"))));
    }

    #[test]
    fn switches_and_invalid_solutions_are_announced_and_not_given_to_the_autopilot() {
        let mut g = Gateway::new(Config::default(), 0).unwrap();
        let mut out = Vec::new();
        g.on_selected(&sel(SolutionStatus::Valid), 0, &mut out);
        let mut b = sel(SolutionStatus::Invalid);
        b.nav.estimator_id = name("thesis").unwrap();
        b.switches = 1;
        b.reason = SelectReason::SourceInvalid;
        g.on_selected(&b, 10_000, &mut out);
        let texts: Vec<String> = out
            .iter()
            .filter_map(|(_, m)| match m {
                MavMessage::STATUSTEXT(s) => Some(s.text.to_str().unwrap_or("").to_string()),
                _ => None,
            })
            .collect();
        assert_eq!(
            texts,
            [
                "uavnav: selected thesis (source invalid)",
                "uavnav: solution invalid"
            ]
        );
        out.clear();
        g.poll(20_000, &mut out);
        let MavMessage::GPS_INPUT(d) = &out
            .iter()
            .find(|(_, m)| matches!(m, MavMessage::GPS_INPUT(_)))
            .unwrap()
            .1
        else {
            unreachable!()
        };
        assert_eq!(d.fix_type, apm::GpsFixType::GPS_FIX_TYPE_NO_FIX);
        assert_eq!(d.ignore_flags, apm::GpsInputIgnoreFlags::all());
    }

    #[test]
    fn gps_input_uses_geoid_dops_and_time_of_the_fix() {
        let mut g = Gateway::new(Config::default(), 0).unwrap();
        let fix = GnssFix {
            t_us: 1_000_000,
            utc: Some(common::msg::UtcTime {
                year: 2026,
                month: 12,
                day: 12,
                ..Default::default()
            }),
            fix: FixType::Fix3D,
            num_sv: 14,
            lat_deg: 48.0,
            lon_deg: 11.0,
            height_ellipsoid_m: 500.0,
            height_msl_m: Some(453.0),
            hdop: Some(0.8),
            vdop: Some(1.1),
            ..Default::default()
        };
        g.on_gnss(&fix, 0);
        let mut s = sel(SolutionStatus::Valid);
        s.nav.t_us = 1_500_000;
        let mut out = Vec::new();
        g.on_selected(&s, 0, &mut out);
        g.poll(0, &mut out);
        let d = out
            .iter()
            .find_map(|(_, m)| match m {
                MavMessage::GPS_INPUT(d) => Some(d.clone()),
                _ => None,
            })
            .unwrap();
        assert_eq!(d.fix_type, apm::GpsFixType::GPS_FIX_TYPE_3D_FIX);
        assert_eq!(d.ignore_flags, apm::GpsInputIgnoreFlags::empty());
        assert_eq!(d.alt, 453.0);
        assert_eq!((d.hdop, d.satellites_visible), (0.8, 14));
        assert_eq!(d.yaw, 9000);
        assert!((d.horiz_accuracy - 2f32.sqrt()).abs() < 1e-6);
        // 2026-12-12T00:00:00.5 UTC = GPS week 2448, Saturday 00:00:18.5 (`date` + 18 s).
        assert_eq!(d.time_week, 2448);
        assert_eq!(d.time_week_ms, 6 * 86_400_000 + 18_500);
    }
}
