//! Offline replay: run an estimator over a replay CSV file (`docs/replay-csv-v1.md`,
//! read with [`common::replay`]) and write its solution, error statistics against the
//! file's `truth` rows and plots.
//!
//! The records are fed to the estimator in file (time) order. Options drop GNSS over
//! given intervals ([`Outage`], times in seconds from the first record of the file) and
//! disable any aiding source. `baro_alt` records (ISA altitude) are converted to static
//! pressure with the ISA formula before they are fed.
//!
//! # Output CSV
//!
//! One row per output epoch (every IMU sample, or decimated to `rate_hz`), header first.
//! Empty fields are unknown values (never `NaN`).
//!
//! | columns | meaning |
//! |---|---|
//! | `t_us` | time of the solution, sensor clock, µs |
//! | `lat_deg,lon_deg,h_m` | WGS-84 position, height above the ellipsoid (or whatever height the GNSS of the file gives) |
//! | `vn,ve,vd` | NED velocity, m/s |
//! | `roll_deg,pitch_deg,yaw_deg` | Z-Y-X Euler angles, yaw 0..360 |
//! | `sd_pn,sd_pe,sd_pd` | 1σ position, m |
//! | `sd_vn,sd_ve,sd_vd` | 1σ velocity, m/s |
//! | `sd_roll_deg,sd_pitch_deg,sd_yaw_deg` | 1σ attitude, degrees |
//! | `bgx,bgy,bgz` | gyro bias, body FRD, rad/s |
//! | `sd_bgx,sd_bgy,sd_bgz` | 1σ gyro bias, rad/s |
//! | `bax,bay,baz` | accelerometer bias, m/s² (0 if not estimated) |
//! | `p0_pa,sd_p0_pa` | reference pressure `p₀` and its 1σ (empty unless the estimator keeps `p₀`) |
//! | `baro_offset_m,sd_baro_offset_m` | barometer offset and its 1σ (empty unless the estimator keeps an offset) |
//! | `tr_gnss_pos,tr_gnss_vel,tr_height,tr_heading,tr_mag` | normalised innovation test ratios (empty when the source was not fused in the last second) |
//! | `status` | 0 invalid, 1 aligning, 2 degraded, 3 valid |
//! | `flags` | [`common::msg::NavFlags`] bits, decimal |
//! | `reinit,rejected` | re-initialisation count, rejected inputs so far |
//!
//! # Errors against the `truth` rows
//!
//! At every `truth` row the current solution (time of the last IMU sample, at most 50 ms
//! earlier) is compared with it. Epochs where the solution is `Invalid` are skipped, and
//! each quantity is scored only while the estimator flags it valid (`POSITION_VALID`,
//! `HEIGHT_VALID`, `VELOCITY_VALID`, `ATTITUDE_VALID`; yaw once `ALIGNED` or
//! `HEADING_VALID`); the epoch count of every quantity is reported. Errors are estimate
//! minus reference, yaw wrapped to ±180°. Horizontal position uses a local NED frame at
//! the first reference position. The rows are called "truth" only when the file's
//! `# truth:` meta says they are ground truth; otherwise they are a "reference" (see
//! [`reference_label`]).

mod metrics;
pub mod plots;

use std::io::{BufRead, Write};

use common::msg::{BaroReference, BaroSample, NavState};
use common::replay::{ReplayError, ReplayMeta, ReplayReader, ReplayRecord, ReplayWarning};

use crate::estimator::{ParamError, ParamValue};
use crate::registry::{self, UnknownVariant};

pub use metrics::{Containment, ErrorStat, ErrorStats, OutageResult, Summary};

/// A GNSS outage to simulate: fixes with `start_s ≤ t < start_s + duration_s` (seconds
/// from the first record of the file) are not fed.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Outage {
    /// Start, s from the first record.
    pub start_s: f64,
    /// Duration, s.
    pub duration_s: f64,
}

impl std::str::FromStr for Outage {
    type Err = String;
    /// Parse `START_S:DURATION_S`.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let (a, b) = s
            .split_once(':')
            .ok_or_else(|| format!("`{s}`: expected START_S:DURATION_S"))?;
        let start_s: f64 = a
            .trim()
            .parse()
            .map_err(|_| format!("`{a}`: not a number"))?;
        let duration_s: f64 = b
            .trim()
            .parse()
            .map_err(|_| format!("`{b}`: not a number"))?;
        if !(start_s.is_finite() && duration_s.is_finite() && start_s >= 0.0 && duration_s > 0.0) {
            return Err(format!("`{s}`: start must be ≥ 0 and duration > 0"));
        }
        Ok(Self {
            start_s,
            duration_s,
        })
    }
}

/// What to run and how.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayOptions {
    /// Estimator variant (see [`registry::variants`]).
    pub variant: String,
    /// Simulated GNSS outages.
    pub outages: Vec<Outage>,
    /// Feed no GNSS at all.
    pub no_gnss: bool,
    /// Feed no barometer.
    pub no_baro: bool,
    /// Feed no magnetometer.
    pub no_mag: bool,
    /// Output rate, Hz (`None`: one row per IMU sample).
    pub rate_hz: Option<f64>,
    /// Estimator parameters to set before the run.
    pub params: Vec<(String, ParamValue)>,
    /// Keep time series for plots in the report.
    pub keep_series: bool,
}

impl Default for ReplayOptions {
    fn default() -> Self {
        Self {
            variant: "thesis".into(),
            outages: Vec::new(),
            no_gnss: false,
            no_baro: false,
            no_mag: false,
            rate_hz: None,
            params: Vec::new(),
            keep_series: false,
        }
    }
}

/// Errors of an offline replay.
#[derive(Debug, thiserror::Error)]
pub enum OfflineError {
    /// The input could not be read or parsed.
    #[error("input: {0}")]
    Input(#[from] ReplayError),
    /// Writing the output failed.
    #[error("output: {0}")]
    Output(#[from] std::io::Error),
    /// No such estimator.
    #[error(transparent)]
    Variant(#[from] UnknownVariant),
    /// A parameter could not be set.
    #[error("parameter: {0}")]
    Param(#[from] ParamError),
    /// The options are inconsistent.
    #[error("options: {0}")]
    Options(String),
    /// The input has no IMU samples.
    #[error("the input has no IMU samples")]
    NoImu,
}

/// Counters of one run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct Counts {
    /// Records read.
    pub records: u64,
    /// IMU samples fed.
    pub imu: u64,
    /// GNSS fixes fed.
    pub gnss_fed: u64,
    /// GNSS fixes dropped by outages or `no_gnss`.
    pub gnss_dropped: u64,
    /// Barometer samples fed.
    pub baro_fed: u64,
    /// Magnetometer samples fed.
    pub mag_fed: u64,
    /// Reference (`truth`) rows.
    pub truth_rows: u64,
    /// Samples the estimator refused (its `Err` results).
    pub refused: u64,
    /// Output rows written.
    pub rows_out: u64,
}

/// Time series kept for plots (seconds from the first record).
#[derive(Debug, Clone, Default)]
pub struct Series {
    /// Output epochs: time, s.
    pub t_s: Vec<f64>,
    /// Output epochs: latitude, longitude (deg), height (m) of the estimate; NaN while
    /// the solution is invalid.
    pub est_llh: Vec<[f64; 3]>,
    /// Test ratios per output epoch (gnss_pos, gnss_vel, height, heading, mag; NaN =
    /// none, plot-only).
    pub ratios: Vec<[f64; 5]>,
    /// Gyro bias, deg/s, per output epoch.
    pub gyro_bias_deg_s: Vec<[f64; 3]>,
    /// Barometric reference per output epoch (p₀ Pa or offset m; NaN when none).
    pub baro_ref: Vec<f64>,
    /// Reference epochs: time, s.
    pub ref_t_s: Vec<f64>,
    /// Reference latitude, longitude (deg), height (m; NaN when unknown).
    pub ref_llh: Vec<[f64; 3]>,
    /// Errors at reference epochs: N, E, D (m), vN, vE, vD (m/s), roll, pitch, yaw (deg);
    /// NaN where unknown.
    pub err: Vec<[f64; 9]>,
    /// 1σ of the same quantities.
    pub sigma: Vec<[f64; 9]>,
}

/// Everything a replay produced besides the CSV.
#[derive(Debug, Clone)]
pub struct ReplayReport {
    /// Meta data of the input.
    pub meta: ReplayMeta,
    /// Reader warnings (unknown kinds, …).
    pub warnings: Vec<ReplayWarning>,
    /// Counters.
    pub counts: Counts,
    /// Error statistics (`None` when the input has no usable reference rows).
    pub summary: Summary,
    /// Time series (empty unless [`ReplayOptions::keep_series`]).
    pub series: Series,
    /// The final state.
    pub last_state: Option<NavState>,
}

/// `"truth"` if the meta data say the `truth` rows are ground truth, else `"reference"`.
pub fn reference_label(meta: &ReplayMeta) -> &'static str {
    match meta.truth_description() {
        Some(d) => {
            let d = d.to_ascii_lowercase();
            let says_truth = d.contains("ground truth") || d.contains("ground-truth");
            let denies = d.contains("not ground truth")
                || d.contains("not ground-truth")
                || d.contains("not the ground truth");
            if says_truth && !denies {
                "truth"
            } else {
                "reference"
            }
        }
        None => "reference",
    }
}

/// The CSV header of the output, see the module documentation.
pub const OUTPUT_HEADER: &str = "t_us,lat_deg,lon_deg,h_m,vn,ve,vd,roll_deg,pitch_deg,yaw_deg,\
sd_pn,sd_pe,sd_pd,sd_vn,sd_ve,sd_vd,sd_roll_deg,sd_pitch_deg,sd_yaw_deg,\
bgx,bgy,bgz,sd_bgx,sd_bgy,sd_bgz,bax,bay,baz,p0_pa,sd_p0_pa,baro_offset_m,sd_baro_offset_m,\
tr_gnss_pos,tr_gnss_vel,tr_height,tr_heading,tr_mag,status,flags,reinit,rejected";

fn push_f(line: &mut String, v: f64) {
    use std::fmt::Write as _;
    if v.is_finite() {
        let _ = write!(line, ",{v}");
    } else {
        line.push(',');
    }
}

fn push_opt(line: &mut String, v: Option<f64>) {
    match v {
        Some(x) => push_f(line, x),
        None => line.push(','),
    }
}

/// Format one output row (no trailing newline).
pub fn format_row(s: &NavState) -> String {
    use std::fmt::Write as _;
    let mut l = String::with_capacity(400);
    let _ = write!(l, "{}", s.t_us);
    for v in [s.lat_deg, s.lon_deg, s.height_m] {
        push_f(&mut l, v);
    }
    for v in s.vel_ned_mps {
        push_f(&mut l, v);
    }
    for v in [s.roll_deg, s.pitch_deg, s.yaw_deg] {
        push_f(&mut l, v);
    }
    for v in s.sigma.pos_ned_m.iter().chain(&s.sigma.vel_ned_mps) {
        push_f(&mut l, *v);
    }
    for v in s.sigma.att_rad {
        push_f(&mut l, v.to_degrees());
    }
    for v in s.gyro_bias_rad_s.iter().chain(&s.sigma.gyro_bias_rad_s) {
        push_f(&mut l, *v);
    }
    for v in s.accel_bias_mps2 {
        push_f(&mut l, v);
    }
    let (p0, off) = match s.baro_ref {
        BaroReference::P0Pa(p) => (Some((p, s.sigma.baro_ref)), None),
        BaroReference::OffsetM(o) => (None, Some((o, s.sigma.baro_ref))),
        BaroReference::None => (None, None),
    };
    for v in [p0, off] {
        push_opt(&mut l, v.map(|x| x.0));
        push_opt(&mut l, v.map(|x| x.1));
    }
    let t = &s.test_ratios;
    for r in [t.gnss_pos, t.gnss_vel, t.height, t.heading, t.mag] {
        push_opt(&mut l, r.map(f64::from));
    }
    let _ = write!(
        l,
        ",{},{},{},{}",
        s.status as u8, s.flags.0, s.resets.reinit, s.rejected_inputs
    );
    l
}

/// Run a replay: read `input`, feed the estimator, write the CSV to `out`, call
/// `progress(records_read)` every 4096 records.
pub fn run<R: BufRead>(
    input: R,
    opts: &ReplayOptions,
    out: &mut dyn Write,
    progress: &mut dyn FnMut(u64),
) -> Result<ReplayReport, OfflineError> {
    if let Some(r) = opts.rate_hz {
        if !(r.is_finite() && r > 0.0) {
            return Err(OfflineError::Options(format!(
                "output rate {r} Hz must be positive"
            )));
        }
    }
    let mut est = registry::create(&opts.variant, &format!("{}-replay", opts.variant))?;
    for (n, v) in &opts.params {
        est.set_param(n, *v)?;
    }
    let mut reader = ReplayReader::new(input)?;
    writeln!(out, "{OUTPUT_HEADER}")?;
    let mut counts = Counts::default();
    let mut t0: Option<u64> = None;
    let period_us = opts.rate_hz.map(|r| (1e6 / r).max(1.0) as u64);
    let mut next_out: Option<u64> = None;
    let mut acc = metrics::Accumulator::new(&opts.outages, opts.keep_series);
    let mut series = Series::default();
    let mut last_state: Option<NavState> = None;
    let mut latency = LatencyFit::default();
    for rec in reader.by_ref() {
        let rec = rec?;
        counts.records += 1;
        if counts.records % 4096 == 0 {
            progress(counts.records);
        }
        let t = rec.t_us();
        let t0 = *t0.get_or_insert(t);
        let rel_s = (t - t0.min(t)) as f64 * 1e-6;
        let res = match &rec {
            ReplayRecord::Imu(s) => {
                counts.imu += 1;
                let r = est.feed_imu(s);
                let st = est.state();
                latency.imu(&st);
                let due = match (period_us, next_out) {
                    (None, _) => true,
                    (Some(_), None) => true,
                    (Some(_), Some(n)) => t >= n,
                };
                if due {
                    if let Some(p) = period_us {
                        let base = next_out.unwrap_or(t);
                        let mut n = base + p;
                        if n <= t {
                            n = t + p;
                        }
                        next_out = Some(n);
                    }
                    writeln!(out, "{}", format_row(&st))?;
                    counts.rows_out += 1;
                    if opts.keep_series {
                        series.t_s.push(rel_s);
                        series.est_llh.push(if st.status as u8 > 0 {
                            [st.lat_deg, st.lon_deg, st.height_m]
                        } else {
                            [f64::NAN; 3]
                        });
                        let tr = &st.test_ratios;
                        let f = |r: Option<f32>| r.map_or(f64::NAN, f64::from);
                        series.ratios.push([
                            f(tr.gnss_pos),
                            f(tr.gnss_vel),
                            f(tr.height),
                            f(tr.heading),
                            f(tr.mag),
                        ]);
                        let b = st.gyro_bias_rad_s;
                        series.gyro_bias_deg_s.push([
                            b[0].to_degrees(),
                            b[1].to_degrees(),
                            b[2].to_degrees(),
                        ]);
                        series.baro_ref.push(match st.baro_ref {
                            BaroReference::P0Pa(p) | BaroReference::OffsetM(p) => p,
                            BaroReference::None => f64::NAN,
                        });
                    }
                    last_state = Some(st);
                }
                r
            }
            ReplayRecord::Gnss(g) => {
                let dropped = opts.no_gnss
                    || opts
                        .outages
                        .iter()
                        .any(|o| rel_s >= o.start_s && rel_s < o.start_s + o.duration_s);
                if dropped {
                    counts.gnss_dropped += 1;
                    Ok(())
                } else {
                    counts.gnss_fed += 1;
                    if let (Some(n), Some(e)) = (g.vel_n_mps, g.vel_e_mps) {
                        latency.gnss(g.t_us, [n, e]);
                    }
                    est.feed_gnss(g)
                }
            }
            ReplayRecord::Baro(b) if !opts.no_baro => {
                counts.baro_fed += 1;
                est.feed_baro(b)
            }
            ReplayRecord::BaroAlt(b) if !opts.no_baro => {
                counts.baro_fed += 1;
                est.feed_baro(&BaroSample {
                    t_us: b.t_us,
                    pressure_pa: common::atmosphere::isa_pressure(b.h_m),
                    temp_c: None,
                })
            }
            ReplayRecord::Mag(m) if !opts.no_mag => {
                counts.mag_fed += 1;
                est.feed_mag(m)
            }
            ReplayRecord::Truth(tr) => {
                counts.truth_rows += 1;
                if counts.imu > 0 {
                    let st = est.state();
                    acc.add(rel_s, tr, &st, &mut series);
                }
                Ok(())
            }
            _ => Ok(()),
        };
        if res.is_err() {
            counts.refused += 1;
        }
    }
    progress(counts.records);
    out.flush()?;
    if counts.imu == 0 {
        return Err(OfflineError::NoImu);
    }
    let meta = reader.meta().clone();
    let label = reference_label(&meta);
    let mut summary = acc.finish(
        &opts.variant,
        label,
        meta.truth_description(),
        counts,
        last_state.as_ref(),
    );
    summary.gnss = Some(est.gnss_report());
    summary.mag = Some(est.mag_report());
    summary.gnss_latency_fit_s = latency.best();
    Ok(ReplayReport {
        meta,
        warnings: reader.warnings().to_vec(),
        counts,
        summary,
        series,
        last_state,
    })
}

/// The GNSS latency that fits a recording best (`Summary::gnss_latency_fit_s`):
/// [`crate::latency::LatencyFit`] fed with the estimator's own attitude and
/// bias-corrected specific force, on a 5 ms grid over −0.2…1.0 s (a negative figure
/// means the fixes are stamped before their time of validity).
#[derive(Debug)]
struct LatencyFit {
    fit: Box<crate::latency::LatencyFit>,
    last: Option<u64>,
}

impl Default for LatencyFit {
    fn default() -> Self {
        Self {
            fit: Box::new(crate::latency::LatencyFit::new(-0.2, 1.0, 0.005)),
            last: None,
        }
    }
}

impl LatencyFit {
    fn imu(&mut self, st: &NavState) {
        if st.status == common::msg::SolutionStatus::Invalid
            || !st.flags.has(common::msg::NavFlags::ALIGNED)
        {
            self.last = None;
            self.fit.restart();
            return;
        }
        let dt = self
            .last
            .replace(st.t_us)
            .map_or(0.0, |t0| st.t_us.saturating_sub(t0) as f64 * 1e-6);
        let [w, x, y, z] = st.quat_nb;
        let f = st.accel_body_mps2;
        // First two rows of the rotation matrix of q = [w, x, y, z] (body → NED).
        let r0 = [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ];
        let r1 = [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ];
        let dot = |r: [f64; 3]| r[0] * f[0] + r[1] * f[1] + r[2] * f[2];
        self.fit.imu(st.t_us, [dot(r0) * dt, dot(r1) * dt]);
    }

    fn gnss(&mut self, t_us: u64, vel_ne: [f64; 2]) {
        self.fit.gnss(t_us, vel_ne);
    }

    fn best(&mut self) -> Option<f64> {
        self.fit.finish();
        self.fit.best()
    }
}

/// Parse `name=value` into a parameter (`true`/`false` → Bool, else a number).
pub fn parse_param(s: &str) -> Result<(String, ParamValue), String> {
    let (n, v) = s
        .split_once('=')
        .ok_or_else(|| format!("`{s}`: expected NAME=VALUE"))?;
    let v = v.trim();
    let val = match v {
        "true" => ParamValue::Bool(true),
        "false" => ParamValue::Bool(false),
        _ => ParamValue::F64(
            v.parse()
                .map_err(|_| format!("`{v}`: not a number or true/false"))?,
        ),
    };
    Ok((n.trim().to_string(), val))
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::replay::ReplayMeta;

    #[test]
    fn outage_parsing() {
        let o: Outage = "100:30".parse().unwrap();
        assert_eq!(
            o,
            Outage {
                start_s: 100.0,
                duration_s: 30.0
            }
        );
        assert!("100".parse::<Outage>().is_err());
        assert!("-1:3".parse::<Outage>().is_err());
        assert!("1:0".parse::<Outage>().is_err());
        assert!("a:3".parse::<Outage>().is_err());
    }

    #[test]
    fn labels() {
        let mut m = ReplayMeta::default();
        assert_eq!(reference_label(&m), "reference");
        m.truth = vec!["simulator ground truth".into()];
        assert_eq!(reference_label(&m), "truth");
        m.truth = vec!["PX4's own onboard estimates, not ground truth: ATT".into()];
        assert_eq!(reference_label(&m), "reference");
    }

    #[test]
    fn header_and_row_have_the_same_width() {
        let s = NavState::default();
        let row = format_row(&s);
        assert_eq!(
            row.split(',').count(),
            OUTPUT_HEADER.split(',').count(),
            "{row}"
        );
        assert!(OUTPUT_HEADER
            .starts_with("t_us,lat_deg,lon_deg,h_m,vn,ve,vd,roll_deg,pitch_deg,yaw_deg,"));
    }

    #[test]
    fn params_parse() {
        assert_eq!(
            parse_param("gating=true").unwrap(),
            ("gating".into(), ParamValue::Bool(true))
        );
        assert_eq!(
            parse_param("r_baro=12.5").unwrap(),
            ("r_baro".into(), ParamValue::F64(12.5))
        );
        assert!(parse_param("r_baro").is_err());
        assert!(parse_param("r_baro=x").is_err());
    }
}
