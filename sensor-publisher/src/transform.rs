//! Degrade a replay stream the way real loggers and receivers do: strip optional fields,
//! drop sensors, decimate the IMU or the GNSS, add a gyro or accelerometer bias, time-stamp
//! the fixes at their arrival instead of their time of validity.
//!
//! Every output is still a valid replay CSV v1 stream (`docs/replay-csv-v1.md`): only
//! fields the format allows to be empty are emptied, records stay sorted by time, and
//! the `truth` rows are passed through untouched so that a run on the transformed stream
//! is scored against the same reference as the intact one.
//!
//! | option | effect |
//! |---|---|
//! | [`Strip::Accuracy`] | `hacc_m`, `vacc_m`, `sacc_mps` empty (a receiver that reports no accuracy: NMEA-only, many MAVLink/ROS bridges) |
//! | [`Strip::VelD`] | `vd` empty |
//! | [`Strip::Velocity`] | `vn`, `ve`, `vd` empty (position-only receiver) |
//! | [`Strip::NumSv`] | `nsv` empty (unknown, read back as 0) |
//! | [`Strip::BaroTemp`] | `baro` `t_c` empty |
//! | [`Drop::Mag`], [`Drop::Baro`] | no `mag` rows; no `baro` / `baro_alt` rows |
//! | `imu_hz` | IMU decimated to this rate (a whole number of input samples per output row, the nearest to the period): `imu` rows become `dimu` rows, their increments integrated (trapezoid) over each output interval that ends at the row's time, as a logger that down-samples without aliasing does (a mean rate stamped at the interval's end would be the interval's middle: half an interval of IMU latency in rows the format defines as point samples); `dimu` increments are summed |
//! | `imu_sampled_hz` | IMU decimated to this rate by **point sampling**: every row is the last `imu` sample of its interval as it is (an autopilot's telemetry stream — MAVLink `RAW_IMU`/`SCALED_IMU` at 10 Hz — whose rows alias the vibration and rotation between them); `dimu` increments are summed as with `imu_hz` |
//! | `gyro_bias_dps`, `accel_bias_mps2` | a constant bias added to every IMU row (`dimu`: bias × `dt_s`) |
//! | `gnss_delay_s` | each fix is time-stamped `delay` later (a logger that stamps arrival time, not time of validity); records are re-sorted |
//! | `gnss_hz` | GNSS decimated to at most this rate |
//!
//! ```
//! use common::replay::ReplayRecord;
//! use sensor_publisher::transform::{Transform, Strip};
//! let t: Transform = "strip=acc,vd;drop=mag;imu_hz=50".parse().unwrap();
//! assert!(t.strip.contains(&Strip::Accuracy));
//! let (out, stats) = t.apply(&[]).unwrap();
//! assert!(out.is_empty() && stats.records_in == 0);
//! ```

use common::msg::{ImuData, ImuSample};
use common::replay::ReplayRecord;

/// A field group to empty.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Strip {
    /// `hacc_m`, `vacc_m`, `sacc_mps` (name `acc`).
    Accuracy,
    /// `vd` (name `vd`).
    VelD,
    /// `vn`, `ve`, `vd` (name `vel`).
    Velocity,
    /// `nsv` (name `nsv`).
    NumSv,
    /// Barometer temperature `t_c` (name `baro_t`).
    BaroTemp,
}

impl Strip {
    /// All groups with their names.
    pub const ALL: [(Strip, &'static str); 5] = [
        (Strip::Accuracy, "acc"),
        (Strip::VelD, "vd"),
        (Strip::Velocity, "vel"),
        (Strip::NumSv, "nsv"),
        (Strip::BaroTemp, "baro_t"),
    ];
    /// The option name.
    pub fn name(self) -> &'static str {
        Self::ALL
            .iter()
            .find(|(s, _)| *s == self)
            .map_or("?", |(_, n)| n)
    }
    /// Look a group up by name.
    pub fn from_name(s: &str) -> Option<Self> {
        Self::ALL.iter().find(|(_, n)| *n == s).map(|(k, _)| *k)
    }
}

/// A sensor to drop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Drop {
    /// `mag` rows (name `mag`).
    Mag,
    /// `baro` and `baro_alt` rows (name `baro`).
    Baro,
    /// `gnss` rows (name `gnss`).
    Gnss,
}

impl Drop {
    /// All sensors with their names.
    pub const ALL: [(Drop, &'static str); 3] = [
        (Drop::Mag, "mag"),
        (Drop::Baro, "baro"),
        (Drop::Gnss, "gnss"),
    ];
    /// The option name.
    pub fn name(self) -> &'static str {
        Self::ALL
            .iter()
            .find(|(s, _)| *s == self)
            .map_or("?", |(_, n)| n)
    }
    /// Look a sensor up by name.
    pub fn from_name(s: &str) -> Option<Self> {
        Self::ALL.iter().find(|(_, n)| *n == s).map(|(k, _)| *k)
    }
}

/// Errors of a transform (bad options).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TransformError {
    /// An option value is out of range.
    #[error("transform option `{option}`: {reason}")]
    Invalid {
        /// The option.
        option: &'static str,
        /// Why.
        reason: String,
    },
    /// A name that is not a strip group, a sensor or an option.
    #[error("transform: unknown {what} `{name}` (known: {known})")]
    Unknown {
        /// What kind of name.
        what: &'static str,
        /// The name.
        name: String,
        /// The known names.
        known: String,
    },
}

/// What to do to a stream. The default changes nothing.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Transform {
    /// Field groups to empty.
    pub strip: Vec<Strip>,
    /// Sensors to drop.
    pub drop: Vec<Drop>,
    /// Decimate the IMU to this rate, Hz (whole input samples per output row).
    pub imu_hz: Option<f64>,
    /// With `imu_hz`: keep the last rate sample of each interval as it is instead of
    /// the interval's mean (`imu_sampled_hz`: an autopilot's telemetry stream, whose
    /// rows are point samples with the vibration and rotation between them aliased).
    pub imu_point: bool,
    /// Constant gyro bias to add, body FRD, °/s.
    pub gyro_bias_dps: Option<[f64; 3]>,
    /// Constant accelerometer bias to add, body FRD, m/s².
    pub accel_bias_mps2: Option<[f64; 3]>,
    /// Time-stamp GNSS fixes this much later, s.
    pub gnss_delay_s: Option<f64>,
    /// Decimate GNSS to at most this rate, Hz.
    pub gnss_hz: Option<f64>,
}

/// What a transform did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TransformStats {
    /// Records read.
    pub records_in: u64,
    /// Records written.
    pub records_out: u64,
    /// IMU rows read / written.
    pub imu_in: u64,
    /// IMU rows written.
    pub imu_out: u64,
    /// GNSS rows read.
    pub gnss_in: u64,
    /// GNSS rows written.
    pub gnss_out: u64,
    /// Rows dropped with their sensor.
    pub dropped: u64,
}

fn bad(option: &'static str, reason: impl Into<String>) -> TransformError {
    TransformError::Invalid {
        option,
        reason: reason.into(),
    }
}

fn rate(option: &'static str, v: Option<f64>) -> Result<(), TransformError> {
    match v {
        Some(r) if !(r.is_finite() && r > 0.0 && r <= 100_000.0) => {
            Err(bad(option, format!("{r} Hz must be in (0, 100000]")))
        }
        _ => Ok(()),
    }
}

/// Parse `X` (all three axes) or `X,Y,Z`.
pub fn parse_vec3(option: &'static str, s: &str) -> Result<[f64; 3], TransformError> {
    let v: Vec<f64> = s
        .split([',', ':'])
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| bad(option, format!("`{s}`: not a number")))?;
    let v = match v.as_slice() {
        [x] => [*x; 3],
        [x, y, z] => [*x, *y, *z],
        _ => return Err(bad(option, format!("`{s}`: expected X or X,Y,Z"))),
    };
    if v.iter().any(|x| !x.is_finite()) {
        return Err(bad(option, format!("`{s}`: not finite")));
    }
    Ok(v)
}

impl Transform {
    /// True if the transform changes nothing.
    pub fn is_identity(&self) -> bool {
        *self == Self::default()
    }

    /// Check the option values.
    pub fn validate(&self) -> Result<(), TransformError> {
        rate("imu_hz", self.imu_hz)?;
        rate("gnss_hz", self.gnss_hz)?;
        if let Some(d) = self.gnss_delay_s {
            if !(d.is_finite() && (0.0..=60.0).contains(&d)) {
                return Err(bad("gnss_delay_s", format!("{d} s must be in [0, 60]")));
            }
        }
        for (o, v) in [
            ("gyro_bias", self.gyro_bias_dps),
            ("accel_bias", self.accel_bias_mps2),
        ] {
            if v.is_some_and(|b| b.iter().any(|x| !x.is_finite())) {
                return Err(bad(o, "not finite"));
            }
        }
        Ok(())
    }

    /// A short description, e.g. `strip=acc,vd;imu_hz=50` (the [`std::str::FromStr`]
    /// syntax; `intact` for the identity).
    pub fn describe(&self) -> String {
        let mut p: Vec<String> = Vec::new();
        if !self.strip.is_empty() {
            let n: Vec<&str> = self.strip.iter().map(|s| s.name()).collect();
            p.push(format!("strip={}", n.join(",")));
        }
        if !self.drop.is_empty() {
            let n: Vec<&str> = self.drop.iter().map(|s| s.name()).collect();
            p.push(format!("drop={}", n.join(",")));
        }
        if let Some(r) = self.imu_hz {
            if self.imu_point {
                p.push(format!("imu_sampled_hz={r}"));
            } else {
                p.push(format!("imu_hz={r}"));
            }
        }
        let v3 = |v: [f64; 3]| {
            if v[0] == v[1] && v[1] == v[2] {
                format!("{}", v[0])
            } else {
                format!("{},{},{}", v[0], v[1], v[2])
            }
        };
        if let Some(b) = self.gyro_bias_dps {
            p.push(format!("gyro_bias_dps={}", v3(b)));
        }
        if let Some(b) = self.accel_bias_mps2 {
            p.push(format!("accel_bias_mps2={}", v3(b)));
        }
        if let Some(d) = self.gnss_delay_s {
            p.push(format!("gnss_delay_s={d}"));
        }
        if let Some(r) = self.gnss_hz {
            p.push(format!("gnss_hz={r}"));
        }
        if p.is_empty() {
            "intact".into()
        } else {
            p.join(";")
        }
    }

    fn strips(&self, s: Strip) -> bool {
        self.strip.contains(&s)
    }
    fn drops(&self, d: Drop) -> bool {
        self.drop.contains(&d)
    }

    /// Apply the transform to a stream of records in time order; returns the new stream
    /// (in time order) and counters.
    pub fn apply(
        &self,
        input: &[ReplayRecord],
    ) -> Result<(Vec<ReplayRecord>, TransformStats), TransformError> {
        self.validate()?;
        let mut st = TransformStats {
            records_in: input.len() as u64,
            ..Default::default()
        };
        let mut out: Vec<ReplayRecord> = Vec::with_capacity(input.len());
        let mut imu = ImuDecimator::new(self.imu_hz, self.imu_point);
        let gnss_period_us = self.gnss_hz.map(|r| 1e6 / r);
        let mut gnss_next: Option<f64> = None;
        let mut gnss_last_dt: f64 = 0.0;
        let mut gnss_last_t: Option<u64> = None;
        let delay_us = self.gnss_delay_s.map_or(0, |d| (d * 1e6).round() as u64);
        let mut delayed = false;
        for rec in input {
            match rec {
                ReplayRecord::Imu(s) => {
                    st.imu_in += 1;
                    let s = self.biased(s);
                    if let Some(s) = imu.push(s) {
                        st.imu_out += 1;
                        out.push(ReplayRecord::Imu(s));
                    }
                }
                ReplayRecord::Mag(_) if self.drops(Drop::Mag) => st.dropped += 1,
                ReplayRecord::Baro(_) | ReplayRecord::BaroAlt(_) if self.drops(Drop::Baro) => {
                    st.dropped += 1
                }
                ReplayRecord::Baro(b) => {
                    let mut b = *b;
                    if self.strips(Strip::BaroTemp) {
                        b.temp_c = None;
                    }
                    out.push(ReplayRecord::Baro(b));
                }
                ReplayRecord::Gnss(_) if self.drops(Drop::Gnss) => {
                    st.gnss_in += 1;
                    st.dropped += 1
                }
                ReplayRecord::Gnss(g) => {
                    st.gnss_in += 1;
                    let t = g.t_us as f64;
                    if let Some(prev) = gnss_last_t {
                        if g.t_us > prev {
                            gnss_last_dt = (g.t_us - prev) as f64;
                        }
                    }
                    gnss_last_t = Some(g.t_us);
                    if let Some(p) = gnss_period_us {
                        // Keep a fix when it is at least one period (less half an input
                        // interval, for jittered stamps) after the last one kept.
                        let keep = gnss_next.is_none_or(|n| t >= n - 0.5 * gnss_last_dt);
                        if !keep {
                            continue;
                        }
                        gnss_next = Some(match gnss_next {
                            Some(n) if n + p > t => n + p,
                            _ => t + p,
                        });
                    }
                    let mut g = *g;
                    if self.strips(Strip::Accuracy) {
                        g.hacc_m = None;
                        g.vacc_m = None;
                        g.sacc_mps = None;
                    }
                    if self.strips(Strip::VelD) || self.strips(Strip::Velocity) {
                        g.vel_d_mps = None;
                    }
                    if self.strips(Strip::Velocity) {
                        g.vel_n_mps = None;
                        g.vel_e_mps = None;
                        g.ground_speed_mps = None;
                        g.course_deg = None;
                    }
                    if self.strips(Strip::NumSv) {
                        g.num_sv = 0;
                    }
                    if delay_us > 0 {
                        g.t_us += delay_us;
                        delayed = true;
                    }
                    st.gnss_out += 1;
                    out.push(ReplayRecord::Gnss(g));
                }
                other => out.push(*other),
            }
        }
        if delayed {
            // Stable: records with equal times keep their order.
            out.sort_by_key(|r| r.t_us());
        }
        st.records_out = out.len() as u64;
        Ok((out, st))
    }

    fn biased(&self, s: &ImuSample) -> ImuSample {
        let mut s = *s;
        let gb = self.gyro_bias_dps.unwrap_or([0.0; 3]).map(f64::to_radians);
        let ab = self.accel_bias_mps2.unwrap_or([0.0; 3]);
        if self.gyro_bias_dps.is_none() && self.accel_bias_mps2.is_none() {
            return s;
        }
        match &mut s.data {
            ImuData::Rate {
                gyro_rad_s,
                accel_mps2,
            } => {
                for i in 0..3 {
                    gyro_rad_s[i] += gb[i];
                    accel_mps2[i] += ab[i];
                }
            }
            ImuData::Delta {
                dt_s,
                dtheta_rad,
                dvel_mps,
            } => {
                for i in 0..3 {
                    dtheta_rad[i] += gb[i] * *dt_s;
                    dvel_mps[i] += ab[i] * *dt_s;
                }
            }
        }
        s
    }
}

/// IMU decimation: window means of rate samples, sums of increments.
struct ImuDecimator {
    period_us: Option<f64>,
    point: bool,
    last_out_t: Option<u64>,
    last_in_t: Option<u64>,
    last_dt_us: f64,
    sum_g: [f64; 3],
    sum_a: [f64; 3],
    sum_dt: f64,
    clip: u8,
    /// The previous `imu` row's rates (the trapezoid of the increments).
    last_rate: Option<([f64; 3], [f64; 3])>,
}

impl ImuDecimator {
    /// Add one increment to the interval's, both resolved in the body frame at the
    /// interval's start (as the estimators read a `dimu` row): the velocity increment
    /// rotated by the angle turned so far plus half its own (sculling), the angle with
    /// the coning term ½ θ × δθ (Savage 1998, Part 1, first order). A plain sum lost the
    /// rotation in a turn: 0.03 rad in 0.1 s at 0.3 rad/s, 1–2 % of the increment, a
    /// false acceleration as large as a degree of tilt.
    fn accumulate(&mut self, dth: [f64; 3], dv: [f64; 3], dt_s: f64) {
        let half: [f64; 3] = core::array::from_fn(|i| self.sum_g[i] + 0.5 * dth[i]);
        let rot = crate::sim::math::cross(half, dv);
        let con = crate::sim::math::cross(self.sum_g, dth);
        for i in 0..3 {
            self.sum_a[i] += dv[i] + rot[i];
            self.sum_g[i] += dth[i] + 0.5 * con[i];
        }
        self.sum_dt += dt_s;
    }

    fn new(hz: Option<f64>, point: bool) -> Self {
        Self {
            period_us: hz.map(|r| 1e6 / r),
            point,
            last_out_t: None,
            last_in_t: None,
            last_dt_us: 0.0,
            sum_g: [0.0; 3],
            sum_a: [0.0; 3],
            sum_dt: 0.0,
            clip: 0,
            last_rate: None,
        }
    }

    fn push(&mut self, s: ImuSample) -> Option<ImuSample> {
        let Some(p) = self.period_us else {
            return Some(s);
        };
        let mut step_s = 0.0;
        if let Some(prev) = self.last_in_t {
            if s.t_us > prev {
                self.last_dt_us = (s.t_us - prev) as f64;
                step_s = self.last_dt_us * 1e-6;
            }
        }
        self.last_in_t = Some(s.t_us);
        let prev_rate = self.last_rate;
        if let ImuData::Rate {
            gyro_rad_s,
            accel_mps2,
        } = s.data
        {
            self.last_rate = Some((gyro_rad_s, accel_mps2));
        }
        let Some(last_out) = self.last_out_t else {
            // The first sample starts the stream as it is.
            self.last_out_t = Some(s.t_us);
            return Some(s);
        };
        self.clip |= s.clip.0;
        match s.data {
            // A point sample is kept as it is: nothing to accumulate.
            ImuData::Rate { .. } if self.point => {}
            ImuData::Rate {
                gyro_rad_s,
                accel_mps2,
            } => {
                // The increments of the point samples (trapezoid) over the interval.
                let (g0, a0) = prev_rate.unwrap_or((gyro_rad_s, accel_mps2));
                let dth: [f64; 3] =
                    core::array::from_fn(|i| 0.5 * (g0[i] + gyro_rad_s[i]) * step_s);
                let dv: [f64; 3] = core::array::from_fn(|i| 0.5 * (a0[i] + accel_mps2[i]) * step_s);
                self.accumulate(dth, dv, step_s);
            }
            ImuData::Delta {
                dt_s,
                dtheta_rad,
                dvel_mps,
            } => {
                self.accumulate(dtheta_rad, dvel_mps, dt_s);
            }
        }
        let elapsed = s.t_us.saturating_sub(last_out) as f64;
        if elapsed < p - 0.5 * self.last_dt_us {
            return None;
        }
        let data = match s.data {
            // A point sample: the row as it is.
            ImuData::Rate { .. } if self.point => s.data,
            // The interval's increments: a mean rate would be a point sample of the
            // interval's middle stamped at its end (half an interval of IMU latency, in
            // the replay format's `imu` rows, which are point samples).
            ImuData::Rate { .. } | ImuData::Delta { .. } => ImuData::Delta {
                dt_s: self.sum_dt,
                dtheta_rad: self.sum_g,
                dvel_mps: self.sum_a,
            },
        };
        let out = ImuSample {
            t_us: s.t_us,
            data,
            temp_c: s.temp_c,
            clip: common::msg::ClipFlags(self.clip),
        };
        self.last_out_t = Some(s.t_us);
        self.sum_g = [0.0; 3];
        self.sum_a = [0.0; 3];
        self.sum_dt = 0.0;
        self.clip = 0;
        Some(out)
    }
}

/// Parse the compact syntax `strip=acc,vd;drop=mag,baro;imu_hz=50;gyro_bias_dps=3;
/// accel_bias_mps2=0.2,0,0;gnss_delay_s=0.2;gnss_hz=1` (any subset, any order; `intact`
/// or an empty string is the identity).
impl std::str::FromStr for Transform {
    type Err = TransformError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let mut t = Transform::default();
        let s = s.trim();
        if s.is_empty() || s == "intact" {
            return Ok(t);
        }
        let num = |o: &'static str, v: &str| {
            v.trim()
                .parse::<f64>()
                .map_err(|_| bad(o, format!("`{v}`: not a number")))
        };
        for part in s.split(';').map(str::trim).filter(|p| !p.is_empty()) {
            let (k, v) = part.split_once('=').ok_or_else(|| TransformError::Unknown {
                what: "option",
                name: part.to_string(),
                known: "strip=, drop=, imu_hz=, imu_sampled_hz=, gyro_bias_dps=, accel_bias_mps2=, gnss_delay_s=, gnss_hz=".into(),
            })?;
            match k.trim() {
                "strip" => t.strip.extend(parse_strip(v)?),
                "drop" => t.drop.extend(parse_drop(v)?),
                "imu_hz" => t.imu_hz = Some(num("imu_hz", v)?),
                "imu_sampled_hz" => {
                    t.imu_hz = Some(num("imu_sampled_hz", v)?);
                    t.imu_point = true;
                }
                "gnss_hz" => t.gnss_hz = Some(num("gnss_hz", v)?),
                "gnss_delay_s" => t.gnss_delay_s = Some(num("gnss_delay_s", v)?),
                "gyro_bias_dps" => t.gyro_bias_dps = Some(parse_vec3("gyro_bias_dps", v)?),
                "accel_bias_mps2" => t.accel_bias_mps2 = Some(parse_vec3("accel_bias_mps2", v)?),
                other => return Err(TransformError::Unknown {
                    what: "option",
                    name: other.to_string(),
                    known:
                        "strip, drop, imu_hz, imu_sampled_hz, gyro_bias_dps, accel_bias_mps2, gnss_delay_s, gnss_hz"
                            .into(),
                }),
            }
        }
        t.validate()?;
        Ok(t)
    }
}

/// Parse a comma-separated list of strip groups (`acc,vd,vel,nsv,baro_t`).
pub fn parse_strip(s: &str) -> Result<Vec<Strip>, TransformError> {
    s.split(',')
        .map(str::trim)
        .filter(|x| !x.is_empty())
        .map(|n| {
            Strip::from_name(n).ok_or_else(|| TransformError::Unknown {
                what: "field group",
                name: n.to_string(),
                known: Strip::ALL.map(|(_, n)| n).join(", "),
            })
        })
        .collect()
}

/// Parse a comma-separated list of sensors to drop (`mag,baro,gnss`).
pub fn parse_drop(s: &str) -> Result<Vec<Drop>, TransformError> {
    s.split(',')
        .map(str::trim)
        .filter(|x| !x.is_empty())
        .map(|n| {
            Drop::from_name(n).ok_or_else(|| TransformError::Unknown {
                what: "sensor",
                name: n.to_string(),
                known: Drop::ALL.map(|(_, n)| n).join(", "),
            })
        })
        .collect()
}

/// The transforms of the degraded-input matrix (issue "estimators on real recordings"):
/// name and transform, intact first.
pub fn matrix() -> Vec<(&'static str, Transform)> {
    let t = |s: &str| s.parse::<Transform>().unwrap_or_default();
    vec![
        ("intact", Transform::default()),
        ("no-acc", t("strip=acc")),
        ("no-vd", t("strip=vd")),
        ("no-vel", t("strip=vel")),
        ("no-nsv", t("strip=nsv")),
        ("no-mag", t("drop=mag")),
        ("no-baro", t("drop=baro")),
        ("imu-50hz", t("imu_hz=50")),
        ("imu-10hz", t("imu_hz=10")),
        ("gyro+3dps", t("gyro_bias_dps=3")),
        ("gnss+0.2s", t("gnss_delay_s=0.2")),
        ("gnss-1hz", t("gnss_hz=1")),
    ]
}

/// A [`std::io::Write`] adapter for replay CSV v1 text that writes the `nsv` field of
/// every `gnss` line whose satellite count is 0 as empty (unknown), as the spec asks of a
/// writer that does not know it (the reader reads both as 0).
pub struct BlankZeroNsv<W: std::io::Write> {
    inner: W,
    line: Vec<u8>,
}

impl<W: std::io::Write> BlankZeroNsv<W> {
    /// Wrap a writer.
    pub fn new(inner: W) -> Self {
        Self {
            inner,
            line: Vec::with_capacity(256),
        }
    }
    fn emit(&mut self) -> std::io::Result<()> {
        let l = &self.line;
        // `t_us,gnss,fix,0,…` → `t_us,gnss,fix,,…`
        let mut commas = l
            .iter()
            .enumerate()
            .filter(|(_, c)| **c == b',')
            .map(|(i, _)| i);
        let (c1, c2, c3, c4) = (commas.next(), commas.next(), commas.next(), commas.next());
        if let (Some(c1), Some(c2), Some(c3), Some(c4)) = (c1, c2, c3, c4) {
            if &l[c1 + 1..c2] == b"gnss" && &l[c3 + 1..c4] == b"0" {
                self.inner.write_all(&l[..=c3])?;
                self.inner.write_all(&l[c4..])?;
                self.line.clear();
                return Ok(());
            }
        }
        self.inner.write_all(l)?;
        self.line.clear();
        Ok(())
    }
    /// Flush and return the inner writer.
    pub fn into_inner(mut self) -> std::io::Result<W> {
        if !self.line.is_empty() {
            self.emit()?;
        }
        self.inner.flush()?;
        Ok(self.inner)
    }
}

impl<W: std::io::Write> std::io::Write for BlankZeroNsv<W> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        for &b in buf {
            self.line.push(b);
            if b == b'\n' {
                self.emit()?;
            }
        }
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::msg::{BaroSample, ClipFlags, FixType, GnssFix, MagSample};

    fn imu(t_us: u64, g: f64) -> ReplayRecord {
        ReplayRecord::Imu(ImuSample {
            t_us,
            data: ImuData::Rate {
                gyro_rad_s: [g, 0.0, 0.0],
                accel_mps2: [0.0, 0.0, -9.8],
            },
            temp_c: None,
            clip: ClipFlags::default(),
        })
    }
    fn gnss(t_us: u64) -> ReplayRecord {
        ReplayRecord::Gnss(GnssFix {
            t_us,
            fix: FixType::Fix3D,
            num_sv: 9,
            lat_deg: 50.0,
            lon_deg: 14.0,
            height_ellipsoid_m: 300.0,
            vel_n_mps: Some(1.0),
            vel_e_mps: Some(2.0),
            vel_d_mps: Some(0.1),
            hacc_m: Some(1.0),
            vacc_m: Some(2.0),
            sacc_mps: Some(0.2),
            ..Default::default()
        })
    }
    /// 10 s: IMU 200 Hz (gyro x = sample index), GNSS 5 Hz, mag 50 Hz, baro 25 Hz.
    fn stream() -> Vec<ReplayRecord> {
        let mut v = Vec::new();
        for k in 0..2000u64 {
            let t = k * 5000;
            v.push(imu(t, k as f64));
            if k % 4 == 0 {
                v.push(ReplayRecord::Mag(MagSample {
                    t_us: t,
                    field_ut: [20.0, 0.0, 40.0],
                }));
            }
            if k % 8 == 0 {
                v.push(ReplayRecord::Baro(BaroSample {
                    t_us: t,
                    pressure_pa: 97000.0,
                    temp_c: Some(20.0),
                }));
            }
            if k % 40 == 0 {
                v.push(gnss(t));
            }
        }
        v
    }

    #[test]
    fn identity_changes_nothing() {
        let s = stream();
        let (o, st) = Transform::default().apply(&s).unwrap();
        assert_eq!(o, s);
        assert_eq!(st.records_in, st.records_out);
    }

    #[test]
    fn strips_and_drops() {
        let s = stream();
        let t: Transform = "strip=acc,vd,nsv,baro_t;drop=mag".parse().unwrap();
        let (o, st) = t.apply(&s).unwrap();
        assert_eq!(st.dropped, 500);
        assert!(!o.iter().any(|r| matches!(r, ReplayRecord::Mag(_))));
        let mut n = 0;
        for r in &o {
            match r {
                ReplayRecord::Gnss(g) => {
                    n += 1;
                    assert_eq!((g.hacc_m, g.vacc_m, g.sacc_mps), (None, None, None));
                    assert_eq!(g.vel_d_mps, None);
                    assert_eq!(g.vel_n_mps, Some(1.0));
                    assert_eq!(g.num_sv, 0);
                }
                ReplayRecord::Baro(b) => assert_eq!(b.temp_c, None),
                _ => {}
            }
        }
        assert_eq!(n, 50);
        let (o, _) = "drop=baro,gnss"
            .parse::<Transform>()
            .unwrap()
            .apply(&s)
            .unwrap();
        assert!(!o
            .iter()
            .any(|r| matches!(r, ReplayRecord::Baro(_) | ReplayRecord::Gnss(_))));
    }

    #[test]
    fn imu_decimation_averages_over_each_interval() {
        let s = stream();
        let t: Transform = "imu_hz=50".parse().unwrap();
        let (o, st) = t.apply(&s).unwrap();
        assert_eq!(st.imu_in, 2000);
        // The first sample, then one per 4 input samples.
        assert_eq!(st.imu_out, 1 + 1999 / 4);
        let imus: Vec<_> = o
            .iter()
            .filter_map(|r| match r {
                ReplayRecord::Imu(s) => Some(*s),
                _ => None,
            })
            .collect();
        assert_eq!(imus[1].t_us, 20_000);
        // The increments of samples 0..=4 (gyro x = index, 5 ms apart): the trapezoid
        // over 0…20 ms is a mean rate of 2, the rate at the interval's middle.
        let ImuData::Delta {
            dt_s, dtheta_rad, ..
        } = imus[1].data
        else {
            panic!()
        };
        assert!((dt_s - 0.02).abs() < 1e-12);
        assert!((dtheta_rad[0] / dt_s - 2.0).abs() < 1e-9);
        for w in imus.windows(2).skip(1) {
            assert_eq!(w[1].t_us - w[0].t_us, 20_000);
        }
        let (o, st) = "imu_hz=10".parse::<Transform>().unwrap().apply(&s).unwrap();
        assert_eq!(st.imu_out, 1 + 1999 / 20);
        assert!(o.windows(2).all(|w| w[0].t_us() <= w[1].t_us()));
    }

    #[test]
    fn delta_decimation_sums_increments() {
        let d = |t_us| {
            ReplayRecord::Imu(ImuSample {
                t_us,
                data: ImuData::Delta {
                    dt_s: 0.01,
                    dtheta_rad: [0.001, 0.0, 0.0],
                    dvel_mps: [0.0, 0.0, -0.098],
                },
                temp_c: None,
                clip: ClipFlags::default(),
            })
        };
        let s: Vec<_> = (0..101).map(|k| d(k * 10_000)).collect();
        let t: Transform = "imu_hz=10;gyro_bias_dps=3".parse().unwrap();
        let (o, st) = t.apply(&s).unwrap();
        assert_eq!(st.imu_out, 11);
        let ReplayRecord::Imu(ImuSample {
            data: ImuData::Delta {
                dt_s, dtheta_rad, ..
            },
            ..
        }) = o[1]
        else {
            panic!()
        };
        assert!((dt_s - 0.1).abs() < 1e-12);
        let want = 0.01 + 3f64.to_radians() * 0.1;
        assert!((dtheta_rad[0] - want).abs() < 1e-12, "{}", dtheta_rad[0]);
    }

    #[test]
    fn bias_delay_and_gnss_rate() {
        let s = stream();
        let t: Transform = "gyro_bias_dps=1,2,3;accel_bias_mps2=0.5;gnss_delay_s=0.2;gnss_hz=1"
            .parse()
            .unwrap();
        let (o, st) = t.apply(&s).unwrap();
        assert_eq!(st.gnss_in, 50);
        assert_eq!(st.gnss_out, 10);
        assert!(o.windows(2).all(|w| w[0].t_us() <= w[1].t_us()));
        let fixes: Vec<u64> = o
            .iter()
            .filter(|r| matches!(r, ReplayRecord::Gnss(_)))
            .map(|r| r.t_us())
            .collect();
        assert_eq!(fixes[0], 200_000);
        assert_eq!(fixes[1], 1_200_000);
        let ReplayRecord::Imu(ImuSample {
            data:
                ImuData::Rate {
                    gyro_rad_s,
                    accel_mps2,
                },
            ..
        }) = o[0]
        else {
            panic!()
        };
        assert!((gyro_rad_s[2] - 3f64.to_radians()).abs() < 1e-15);
        assert_eq!(accel_mps2, [0.5, 0.5, -9.3]);
    }

    #[test]
    fn bad_options_are_errors() {
        assert!("imu_hz=0".parse::<Transform>().is_err());
        assert!("gnss_hz=-1".parse::<Transform>().is_err());
        assert!("gnss_delay_s=nan".parse::<Transform>().is_err());
        assert!("strip=foo".parse::<Transform>().is_err());
        assert!("drop=imu".parse::<Transform>().is_err());
        assert!("gyro_bias_dps=1,2".parse::<Transform>().is_err());
        assert!("bogus=1".parse::<Transform>().is_err());
        let t = Transform {
            imu_hz: Some(f64::INFINITY),
            ..Default::default()
        };
        assert!(t.apply(&[]).is_err());
    }

    /// `imu_sampled_hz` keeps the last row of each interval as it is; `imu_hz` averages.
    #[test]
    fn point_sampling_keeps_rows_as_they_are() {
        let rows: Vec<ReplayRecord> = (0..=10u64)
            .map(|i| {
                ReplayRecord::Imu(ImuSample {
                    t_us: i * 10_000,
                    data: ImuData::Rate {
                        gyro_rad_s: [i as f64, 0.0, 0.0],
                        accel_mps2: [0.0, 0.0, -9.8],
                    },
                    temp_c: None,
                    clip: Default::default(),
                })
            })
            .collect();
        let gyro_x = |t: &str| -> Vec<f64> {
            let t: Transform = t.parse().unwrap();
            t.apply(&rows)
                .unwrap()
                .0
                .iter()
                .filter_map(|r| match r {
                    ReplayRecord::Imu(ImuSample {
                        data: ImuData::Rate { gyro_rad_s, .. },
                        ..
                    }) => Some(gyro_rad_s[0]),
                    // The mean rate of an interval's increments.
                    ReplayRecord::Imu(ImuSample {
                        data:
                            ImuData::Delta {
                                dt_s, dtheta_rad, ..
                            },
                        ..
                    }) => Some((dtheta_rad[0] / dt_s * 1e6).round() / 1e6),
                    _ => None,
                })
                .collect()
        };
        assert_eq!(gyro_x("imu_sampled_hz=20"), [0.0, 5.0, 10.0]);
        assert_eq!(gyro_x("imu_hz=20"), [0.0, 2.5, 7.5]);
        let t: Transform = "imu_sampled_hz=20".parse().unwrap();
        assert!(t.imu_point && t.describe() == "imu_sampled_hz=20");
    }

    #[test]
    fn describe_round_trips() {
        for (_, t) in matrix() {
            let d = t.describe();
            assert_eq!(d.parse::<Transform>().unwrap(), t, "{d}");
        }
    }

    #[test]
    fn zero_nsv_is_written_empty() {
        use std::io::Write as _;
        let mut w = BlankZeroNsv::new(Vec::new());
        w.write_all(b"# uavnav-replay v1\n1,gnss,3,0,50,14,300,,,,,,\n2,gnss,3,10,50,14,300,,,,,,\n3,imu,0,0,0,0,0,0\n")
            .unwrap();
        let s = String::from_utf8(w.into_inner().unwrap()).unwrap();
        assert_eq!(
            s,
            "# uavnav-replay v1\n1,gnss,3,,50,14,300,,,,,,\n2,gnss,3,10,50,14,300,,,,,,\n3,imu,0,0,0,0,0,0\n"
        );
    }
}
