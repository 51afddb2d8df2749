//! The degraded-input matrix: recordings × input transforms × estimator variants, with
//! the figures the issue "estimators on real recordings" asks for.
//!
//! Recordings: the real logs beside the repository (`../shared/data`: the 2015 PX4
//! octocopter replay CSV and the three PX4 ULog samples; the two ULog samples in
//! `ground-station/tests/data`) converted with the ground station's ULog importer, and
//! simulator runs (circuit, car, fixed-wing with telemetry-rate IMU, and the circuit with
//! consumer-grade MEMS sensors). Transforms: `sensor_publisher::transform::matrix()`.
//!
//! Per run (`Cell`):
//! - `gnss_s`: time from the first usable 3-D fix fed to the first epoch flagged
//!   `GNSS_FUSED` (None: never);
//! - `h_rms_m`: horizontal position error RMS over the epochs flagged `POSITION_VALID`,
//!   and the availability (fraction of reference epochs from 10 s after the first fix
//!   with `POSITION_VALID`);
//! - `roll_rms_deg`, `pitch_rms_deg`: over the epochs flagged `ATTITUDE_VALID`;
//! - `heading_rms_deg`: yaw error RMS over every epoch that is not `Invalid` from 20 s
//!   after the reference first moves faster than 5 m/s (None when it never does);
//! - `heading_gnss`: where the reference has no heading (the octocopter log's is removed,
//!   [`octocopter`]), the heading against the receiver's accelerations
//!   ([`heading_from_gnss`]);
//! - `honesty`: the smallest, over north, east, roll, pitch and yaw, of the fraction of
//!   epochs flagged valid for that quantity whose error lies inside 3σ (with the count).
//!
//! Errors are estimate minus reference at every reference row: the state after the
//! records before it, against the reference interpolated to that state's own time
//! (`reference_at`; with a 10 Hz IMU the state is up to 0.1 s older than the row, and the
//! vehicle's motion in between is not the estimator's error — scored at the row, it had
//! doubled the roll RMS on the fmu-v5 log: 0.97° against 0.38°). Horizontal position in a
//! local frame at the first reference position.

#![allow(dead_code)]

use std::path::{Path, PathBuf};

use common::msg::{FixType, NavFlags, NavState, SolutionStatus};
use common::replay::{ReplayRecord, Truth};
use ekf_worker::estimator::{Estimator, ParamValue};
use sensor_publisher::sim::{self, ScenarioKind, SensorGrade, Simulation};
use sensor_publisher::transform::Transform;

/// A recording ready for the matrix.
#[derive(Clone)]
pub struct Recording {
    /// Short name for the table.
    pub name: String,
    /// Records in time order (truth rows included).
    pub records: Vec<ReplayRecord>,
    /// The reference is ground truth (else another estimator's output).
    pub ground_truth: bool,
}

pub fn wrap_deg(a: f64) -> f64 {
    (a + 540.0).rem_euclid(360.0) - 180.0
}

/// The shared data directory (`../shared/data` beside the repository).
pub fn shared_data() -> Option<PathBuf> {
    let m = Path::new(env!("CARGO_MANIFEST_DIR"));
    [
        m.join("../../shared/data"),
        m.join("../shared/data"),
        PathBuf::from("/work/shared/data"),
    ]
    .into_iter()
    .find(|p| p.join("px4-octocopter-2015.csv").exists())
}

/// Keep records with `t0 ≤ t < t0 + len_s` (seconds from the first record).
fn window(mut v: Vec<ReplayRecord>, len_s: Option<f64>) -> Vec<ReplayRecord> {
    if let (Some(l), Some(first)) = (len_s, v.first().map(|r| r.t_us())) {
        let end = first + (l * 1e6) as u64;
        v.retain(|r| r.t_us() < end);
    }
    v
}

/// The 2015 octocopter log (replay CSV v1), its reference heading removed.
///
/// The log's reference is the 2015 firmware's estimate, whose heading is its
/// magnetometer's: 12–17° from what the log's own GNSS accelerations and specific force
/// say (EQUATIONS.md §9, pinned by `eskf_px4_log`), so it cannot judge a heading to 3°
/// (nor its σ). Its roll, pitch and position stay; the heading is judged against the
/// GNSS accelerations instead ([`heading_from_gnss`]).
pub fn octocopter(dir: &Path, len_s: Option<f64>) -> Recording {
    let f = std::fs::File::open(dir.join("px4-octocopter-2015.csv")).expect("octocopter log");
    let (mut recs, meta, _) = common::replay::read_all(std::io::BufReader::new(f)).expect("parse");
    for r in &mut recs {
        if let ReplayRecord::Truth(t) = r {
            t.yaw_deg = None;
        }
    }
    Recording {
        name: "px4-octo-2015".into(),
        records: window(recs, len_s),
        ground_truth: ekf_worker::offline::reference_label(&meta) == "truth",
    }
}

/// A PX4 ULog converted with the ground station's importer (ground truth when the log
/// has it).
pub fn ulog(path: &Path, name: &str, len_s: Option<f64>) -> Recording {
    let b = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let (imp, err) = ground_station::ulog::import(&b);
    assert!(err.is_none(), "{}: {err:?}", path.display());
    Recording {
        name: name.into(),
        records: window(imp.records, len_s),
        ground_truth: imp.truth_used == ground_station::ulog::TruthUsed::Groundtruth,
    }
}

/// `rec`'s records under the transform `spec` (`sensor_publisher::transform` syntax, as
/// `replay --transform` takes it).
pub fn transformed(rec: &Recording, spec: &str) -> Vec<ReplayRecord> {
    let t: Transform = spec.parse().expect("transform");
    t.apply(&rec.records).expect("transform").0
}

/// A simulator run as records (the order `write_replay` gives: by time of validity).
pub fn simulated(
    name: &str,
    kind: ScenarioKind,
    grade: SensorGrade,
    seed: u64,
    len_s: f64,
) -> Recording {
    let cfg = sim::ScenarioConfig::new(kind, seed)
        .with_duration(len_s)
        .with_sensor_grade(grade)
        .with_truth_rate(10.0);
    let mut v: Vec<ReplayRecord> = Simulation::new(cfg)
        .expect("scenario")
        .filter_map(|e| e.to_replay())
        .collect();
    v.sort_by_key(|r| r.t_us());
    Recording {
        name: name.into(),
        records: v,
        ground_truth: true,
    }
}

/// Every recording of the matrix. `sim_s`: length of the simulator runs; `real_s`: the
/// real logs are cut to this length (None: whole).
pub fn recordings(sim_s: f64, real_s: Option<f64>) -> Vec<Recording> {
    let mut v = Vec::new();
    let dir = shared_data().expect(
        "../shared/data (px4-octocopter-2015.csv and the PX4 ULog samples) not found beside the repository",
    );
    v.push(octocopter(&dir, real_s));
    for (f, n) in [
        ("px4-sitl-mission-events.ulg", "sitl-mission"),
        ("px4-sitl-groundtruth.ulg", "sitl-groundtruth"),
        ("px4-auav-x21-2016.ulg", "auav-2016 (att)"),
    ] {
        v.push(ulog(&dir.join(f), n, real_s));
    }
    let gs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../ground-station/tests/data");
    for (f, n) in [
        ("px4-fmu-v5-sample-small.ulg", "fmu-v5"),
        ("px4-cubeorange-sample-log-small.ulg", "cubeorange (rest)"),
    ] {
        v.push(ulog(&gs.join(f), n, real_s));
    }
    v.push(simulated(
        "sim circuit",
        ScenarioKind::Circuit,
        SensorGrade::Thesis,
        7,
        sim_s,
    ));
    v.push(simulated(
        "sim car",
        ScenarioKind::Car,
        SensorGrade::Thesis,
        7,
        sim_s,
    ));
    v.push(simulated(
        "sim fixed-wing",
        ScenarioKind::FixedWing,
        SensorGrade::Thesis,
        7,
        sim_s,
    ));
    v.push(simulated(
        "sim circuit consumer",
        ScenarioKind::Circuit,
        SensorGrade::Consumer,
        7,
        sim_s,
    ));
    v
}

/// Figures of one run.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Cell {
    /// The recording has usable 3-D fixes.
    pub has_gnss: bool,
    /// Seconds from the first usable 3-D fix to the first `GNSS_FUSED` epoch.
    pub gnss_s: Option<f64>,
    /// Seconds of IMU data after the first usable 3-D fix (a recording that ends less
    /// than 5 s after it cannot fail the 5 s deadline).
    pub gnss_span_s: Option<f64>,
    /// Seconds from the first usable 3-D fix to the first `POSITION_VALID` epoch.
    pub pos_valid_s: Option<f64>,
    /// Horizontal RMS over `POSITION_VALID` epochs, m.
    pub h_rms_m: Option<f64>,
    /// Fraction of reference epochs (from 10 s after the first fix) with position valid.
    pub availability: Option<f64>,
    /// Roll / pitch RMS over `ATTITUDE_VALID` epochs, deg.
    pub roll_rms_deg: Option<f64>,
    /// Pitch RMS, deg.
    pub pitch_rms_deg: Option<f64>,
    /// Heading RMS from 20 s after first > 5 m/s, deg.
    pub heading_rms_deg: Option<f64>,
    /// Where the reference has no heading: the heading against the receiver's
    /// accelerations from 10 s after the first fix ([`heading_from_gnss`]).
    pub heading_gnss: Option<GnssHeading>,
    /// Smallest 3σ containment over the quantities flagged valid, and which.
    pub honesty: Option<(f64, &'static str)>,
    /// Horizontal RMS of the receiver's fixes against the reference, m.
    pub receiver_h_rms_m: Option<f64>,
    /// GNSS latency the estimator used at the end, and the one its fit found, s.
    pub latency_s: Option<f64>,
    /// See `latency_s`.
    pub latency_fit_s: Option<f64>,
}

#[derive(Default)]
struct Rms {
    s: f64,
    n: u64,
}
impl Rms {
    fn add(&mut self, e: f64) {
        self.s += e * e;
        self.n += 1;
    }
    fn get(&self) -> Option<f64> {
        (self.n > 0).then(|| (self.s / self.n as f64).sqrt())
    }
}

#[derive(Default)]
struct Inside {
    inside: u64,
    n: u64,
}
impl Inside {
    fn add(&mut self, e: f64, sigma: f64) {
        if !(e.is_finite() && sigma.is_finite()) {
            return;
        }
        self.n += 1;
        if e.abs() <= 3.0 * sigma {
            self.inside += 1;
        }
    }
}

const R_EARTH_M: f64 = 6_378_137.0;

fn ne_m(lat0: f64, lon0: f64, lat: f64, lon: f64) -> [f64; 2] {
    [
        (lat - lat0).to_radians() * R_EARTH_M,
        wrap_deg(lon - lon0).to_radians() * R_EARTH_M * lat0.to_radians().cos(),
    ]
}

/// The reference's horizontal velocity at a row, if it has one.
fn ref_speed(t: &Truth) -> Option<f64> {
    Some(t.vn?.hypot(t.ve?))
}

/// Horizontal RMS of the receiver's fixes against the nearest earlier reference
/// position (within 0.2 s).
fn receiver_rms(recs: &[ReplayRecord]) -> Option<f64> {
    let mut last: Option<(u64, f64, f64)> = None;
    let mut rms = Rms::default();
    for r in recs {
        match r {
            ReplayRecord::Truth(t) => {
                if let (Some(a), Some(b)) = (t.lat_deg, t.lon_deg) {
                    last = Some((t.t_us, a, b));
                }
            }
            ReplayRecord::Gnss(g) if g.fix as u8 >= FixType::Fix3D as u8 => {
                if let Some((tt, a, b)) = last {
                    if g.t_us.abs_diff(tt) <= 200_000 {
                        let e = ne_m(a, b, g.lat_deg, g.lon_deg);
                        rms.add(e[0].hypot(e[1]));
                    }
                }
            }
            _ => {}
        }
    }
    rms.get()
}

/// First time (µs) the reference moves faster than 5 m/s (from its velocity, or from
/// successive positions when it has none).
fn first_motion_us(recs: &[ReplayRecord]) -> Option<u64> {
    let mut prev: Option<(u64, f64, f64)> = None;
    for r in recs {
        if let ReplayRecord::Truth(t) = r {
            if let Some(v) = ref_speed(t) {
                if v > 5.0 {
                    return Some(t.t_us);
                }
                continue;
            }
            if let (Some(a), Some(b)) = (t.lat_deg, t.lon_deg) {
                if let Some((tp, pa, pb)) = prev {
                    let dt = (t.t_us - tp) as f64 * 1e-6;
                    if dt >= 0.5 {
                        let d = ne_m(pa, pb, a, b);
                        if d[0].hypot(d[1]) / dt > 5.0 {
                            return Some(t.t_us);
                        }
                        prev = Some((t.t_us, a, b));
                    }
                } else {
                    prev = Some((t.t_us, a, b));
                }
            }
        }
    }
    None
}

/// Run one variant over `recs` and score it.
pub fn run(variant: &str, recs: &[ReplayRecord]) -> Cell {
    let mut est: Box<dyn Estimator> =
        ekf_worker::registry::create(variant, "matrix").expect("variant");
    // `UAVNAV_MATRIX_PARAMS=variant:name=value,...`: parameters to try on one variant.
    if let Ok(ps) = std::env::var("UAVNAV_MATRIX_PARAMS") {
        for kv in ps.split(',').filter(|s| !s.is_empty()) {
            let (v, kv) = kv.split_once(':').expect("variant:name=value");
            let (k, val) = kv.split_once('=').expect("variant:name=value");
            if v != variant {
                continue;
            }
            let val = match val {
                "true" | "false" => ParamValue::Bool(val == "true"),
                x => ParamValue::F64(x.parse().expect("number")),
            };
            est.set_param(k, val).expect("parameter");
        }
    }
    run_estimator(est, recs)
}

/// Score an estimator already made and configured on `recs` (see [`run`]).
pub fn run_estimator(mut est: Box<dyn Estimator>, recs: &[ReplayRecord]) -> Cell {
    let mut cell = Cell {
        receiver_h_rms_m: receiver_rms(recs),
        ..Default::default()
    };
    let t_motion = first_motion_us(recs);
    // No reference heading: the heading is judged against the GNSS accelerations.
    let ref_yaw = recs
        .iter()
        .any(|r| matches!(r, ReplayRecord::Truth(t) if t.yaw_deg.is_some()));
    let gnss_heading = t_motion.is_some() && !ref_yaw;
    let mut force_ne: Vec<(u64, [f64; 2])> = Vec::new();
    let mut fixes: Vec<(u64, [f64; 2])> = Vec::new();
    let mut first_fix: Option<u64> = None;
    let mut origin: Option<(f64, f64)> = None;
    let (mut h, mut roll, mut pitch, mut yaw) = (
        Rms::default(),
        Rms::default(),
        Rms::default(),
        Rms::default(),
    );
    let mut ins: [Inside; 5] = Default::default();
    let (mut avail_n, mut avail_ok) = (0u64, 0u64);
    let mut imu_seen = false;
    let mut last_imu_t = 0u64;
    let mut st: Option<NavState> = None;
    let mut truth_hist: std::collections::VecDeque<Truth> = Default::default();
    for r in recs {
        match r {
            ReplayRecord::Imu(s) => {
                imu_seen = true;
                last_imu_t = s.t_us;
            }
            ReplayRecord::Gnss(g) if first_fix.is_none() && g.fix as u8 >= FixType::Fix3D as u8 => {
                first_fix = Some(g.t_us);
                cell.has_gnss = true;
            }
            _ => {}
        }
        feed(est.as_mut(), r);
        // From 10 s after the first fix (as the availability): the window the heading
        // RMS uses, 20 s after moving, is too short on a 70 s flight for this check.
        if let (Some(t0), true) = (first_fix.map(|t| t + 10_000_000), gnss_heading) {
            match r {
                ReplayRecord::Imu(i) if i.t_us >= t0 => {
                    let s = est.state();
                    if s.status != SolutionStatus::Invalid {
                        let (_, f) = i.rate_and_force();
                        force_ne.push((i.t_us, horizontal_ned(&s, f)));
                    }
                }
                ReplayRecord::Gnss(g) if g.fix.is_3d() => {
                    if let (Some(n), Some(e)) = (g.vel_n_mps, g.vel_e_mps) {
                        fixes.push((g.t_us, [n, e]));
                    }
                }
                _ => {}
            }
        }
        let fed = !matches!(r, ReplayRecord::Truth(_) | ReplayRecord::Airspeed(_));
        if fed {
            // Flags of the latest state matter only at GNSS and IMU epochs: look at the
            // state lazily, at reference rows and while waiting for the first fusion.
            if let (Some(ff), true) = (
                first_fix,
                cell.gnss_s.is_none() || cell.pos_valid_s.is_none(),
            ) {
                if matches!(r, ReplayRecord::Imu(_)) {
                    let s = est.state();
                    let dt = (s.t_us.saturating_sub(ff)) as f64 * 1e-6;
                    if cell.gnss_s.is_none() && s.flags.has(NavFlags::GNSS_FUSED) {
                        cell.gnss_s = Some(dt);
                    }
                    if cell.pos_valid_s.is_none() && s.flags.has(NavFlags::POSITION_VALID) {
                        cell.pos_valid_s = Some(dt);
                    }
                }
            }
            st = None;
            continue;
        }
        let ReplayRecord::Truth(row) = r else {
            continue;
        };
        truth_hist.push_back(*row);
        if truth_hist.len() > TRUTH_HIST {
            truth_hist.pop_front();
        }
        if !imu_seen {
            continue;
        }
        let s = st.get_or_insert_with(|| est.state());
        // The reference at the state's own time (a 10 Hz IMU's state is up to 0.1 s older
        // than the row; compared with the row, the vehicle's motion in between would count
        // as error). Rows older than the buffer: not scored.
        let Some(t) = reference_at(&truth_hist, s.t_us) else {
            continue;
        };
        let t = &t;
        if s.status == SolutionStatus::Invalid {
            if let (Some(ff), Some(_)) = (first_fix, t.lat_deg) {
                if t.t_us >= ff + 10_000_000 {
                    avail_n += 1;
                }
            }
            continue;
        }
        let f = s.flags;
        if let (Some(a), Some(b)) = (t.lat_deg, t.lon_deg) {
            let o = *origin.get_or_insert((a, b));
            if let Some(ff) = first_fix {
                if t.t_us >= ff + 10_000_000 {
                    avail_n += 1;
                    if f.has(NavFlags::POSITION_VALID) {
                        avail_ok += 1;
                    }
                }
            }
            if f.has(NavFlags::POSITION_VALID) {
                let r_ = ne_m(o.0, o.1, a, b);
                let e_ = ne_m(o.0, o.1, s.lat_deg, s.lon_deg);
                let e = [e_[0] - r_[0], e_[1] - r_[1]];
                h.add(e[0].hypot(e[1]));
                ins[0].add(e[0], s.sigma.pos_ned_m[0]);
                ins[1].add(e[1], s.sigma.pos_ned_m[1]);
            }
        }
        if f.has(NavFlags::ATTITUDE_VALID) {
            if let Some(rr) = t.roll_deg {
                let e = wrap_deg(s.roll_deg - rr);
                roll.add(e);
                ins[2].add(e, s.sigma.att_rad[0].to_degrees());
            }
            if let Some(pr) = t.pitch_deg {
                let e = wrap_deg(s.pitch_deg - pr);
                pitch.add(e);
                ins[3].add(e, s.sigma.att_rad[1].to_degrees());
            }
        }
        if let Some(yr) = t.yaw_deg {
            let e = wrap_deg(s.yaw_deg - yr);
            if f.has(NavFlags::HEADING_VALID) {
                ins[4].add(e, s.sigma.att_rad[2].to_degrees());
            }
            if let Some(tm) = t_motion {
                if t.t_us >= tm + 20_000_000 {
                    yaw.add(e);
                }
            }
        }
    }
    cell.latency_s = est.gnss_report().latency_s;
    cell.latency_fit_s = est.gnss_report().latency_fit_s;
    cell.gnss_span_s = first_fix.map(|ff| last_imu_t.saturating_sub(ff) as f64 * 1e-6);
    cell.h_rms_m = h.get();
    cell.roll_rms_deg = roll.get();
    cell.pitch_rms_deg = pitch.get();
    cell.heading_rms_deg = yaw.get();
    cell.heading_gnss = heading_from_gnss(&force_ne, &fixes);
    cell.availability = (avail_n > 0).then(|| avail_ok as f64 / avail_n as f64);
    let names = ["north", "east", "roll", "pitch", "yaw"];
    cell.honesty = ins
        .iter()
        .zip(names)
        .filter(|(i, _)| i.n >= 20)
        .map(|(i, n)| (i.inside as f64 / i.n as f64, n))
        .min_by(|a, b| a.0.total_cmp(&b.0));
    cell
}

/// Reference rows kept for [`reference_at`] (≥ 1 s at the logs' rates).
const TRUTH_HIST: usize = 512;
/// Oldest state [`reference_at`] moves the reference back to (a 10 Hz IMU's interval and
/// some), µs.
const MAX_STATE_AGE_US: u64 = 250_000;

/// The reference of the newest row (`hist.back()`) moved to `t_us`: each group of its
/// fields (position, velocity, attitude) interpolated between the two rows around `t_us`
/// that have that group (yaw across ±180°); a group the newest row lacks stays empty, and
/// one whose rows do not reach back to `t_us` is left out. `t_us` not older than the
/// row, or older than `MAX_STATE_AGE_US` (stale): the row as it is.
pub fn reference_at(hist: &std::collections::VecDeque<Truth>, t_us: u64) -> Option<Truth> {
    let row = *hist.back()?;
    // Not older than the row, or stale (an IMU gap: the state has not moved, and that is
    // its error): the row as it is.
    if t_us >= row.t_us || row.t_us - t_us > MAX_STATE_AGE_US {
        return Some(row);
    }
    // The two rows around `t_us` that have the group `has`, and the fraction between.
    let bracket = |has: &dyn Fn(&Truth) -> bool| -> Option<(Truth, Truth, f64)> {
        let mut next = row;
        for r in hist.iter().rev().skip(1) {
            if !has(r) {
                continue;
            }
            if r.t_us <= t_us {
                let k = (t_us - r.t_us) as f64 / (next.t_us - r.t_us).max(1) as f64;
                return Some((*r, next, k));
            }
            next = *r;
        }
        None
    };
    let lerp = |x: Option<f64>, y: Option<f64>, k: f64| Some(x? + (y? - x?) * k);
    let mut out = Truth {
        t_us,
        lat_deg: None,
        lon_deg: None,
        h_m: None,
        vn: None,
        ve: None,
        vd: None,
        roll_deg: None,
        pitch_deg: None,
        yaw_deg: None,
    };
    if row.lat_deg.is_some() {
        if let Some((a, b, k)) = bracket(&|r: &Truth| r.lat_deg.is_some()) {
            out.lat_deg = lerp(a.lat_deg, b.lat_deg, k);
            out.lon_deg = lerp(a.lon_deg, b.lon_deg, k);
            out.h_m = lerp(a.h_m, b.h_m, k);
        }
    }
    if row.vn.is_some() {
        if let Some((a, b, k)) = bracket(&|r: &Truth| r.vn.is_some()) {
            out.vn = lerp(a.vn, b.vn, k);
            out.ve = lerp(a.ve, b.ve, k);
            out.vd = lerp(a.vd, b.vd, k);
        }
    }
    if row.roll_deg.is_some() || row.yaw_deg.is_some() {
        let has = |r: &Truth| r.roll_deg.is_some() || r.yaw_deg.is_some();
        if let Some((a, b, k)) = bracket(&has) {
            out.roll_deg = lerp(a.roll_deg, b.roll_deg, k);
            out.pitch_deg = lerp(a.pitch_deg, b.pitch_deg, k);
            out.yaw_deg = match (a.yaw_deg, b.yaw_deg) {
                (Some(x), Some(y)) => Some(x + wrap_deg(y - x) * k),
                _ => None,
            };
        }
    }
    Some(out)
}

/// The horizontal (N, E) part of a body specific force resolved with a state's attitude.
fn horizontal_ned(s: &NavState, f: [f64; 3]) -> [f64; 2] {
    let (r, p, y) = (
        s.roll_deg.to_radians(),
        s.pitch_deg.to_radians(),
        s.yaw_deg.to_radians(),
    );
    let (sr, cr, sp, cp, sy, cy) = (r.sin(), r.cos(), p.sin(), p.cos(), y.sin(), y.cos());
    // C_bⁿ = R_z(ψ) R_y(θ) R_x(φ): the level frame first, then the heading.
    let lx = cp * f[0] + sr * sp * f[1] + cr * sp * f[2];
    let ly = cr * f[1] - sr * f[2];
    [cy * lx - sy * ly, sy * lx + cy * ly]
}

/// The heading against the receiver's accelerations ([`heading_from_gnss`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GnssHeading {
    /// Rotation that matches the estimator's resolved specific force to the receiver's
    /// accelerations best, deg (the estimator's heading error, sign reversed).
    pub offset_deg: f64,
    /// Its standard deviation from the residuals, deg.
    pub sd_deg: f64,
    /// The receiver latency at which the match is best, s.
    pub latency_s: f64,
}

/// Heading check without a reference heading: the horizontal acceleration of the vehicle
/// is the horizontal specific force resolved in NED (gravity has no horizontal part), and
/// the receiver measures it too, as the change of its velocity. For every fix with a
/// neighbour on each side (≤ 2.5 s apart) the receiver's central difference `a_k` is set
/// against the mean resolved specific force `f_k` over the same interval shifted by a
/// receiver latency `L`; the heading rotation `δ = atan2(Σ f_k × a_k, Σ f_k · a_k)`
/// matches them best (a heading error turns `f_k` about the vertical; any other error
/// adds to both sums alike). `L` is the one of 0…0.6 s (10 ms steps) with the smallest
/// misfit `Σ |a_k − R(δ) f_k|²` — the latency is a property of the recording, but a
/// wrong one turns `δ` by the angle the acceleration turns in `L` (3.5° per 0.1 s on
/// the octocopter log). The σ of `δ` comes from every third pair only, whose errors are
/// independent (no velocity in two differences). None with fewer than 30 intervals or
/// the best `L` at an end of the range.
pub fn heading_from_gnss(
    force_ne: &[(u64, [f64; 2])],
    fixes: &[(u64, [f64; 2])],
) -> Option<GnssHeading> {
    if force_ne.len() < 10 || fixes.len() < 3 {
        return None;
    }
    // Prefix sums of the force for interval means.
    let mut cum = Vec::with_capacity(force_ne.len() + 1);
    cum.push([0.0, 0.0]);
    for (_, f) in force_ne {
        let l = *cum.last().unwrap_or(&[0.0, 0.0]);
        cum.push([l[0] + f[0], l[1] + f[1]]);
    }
    let idx = |t: f64| force_ne.partition_point(|(ti, _)| (*ti as f64) < t);
    // `step`: 1 uses every fix (the latency and the rotation), 3 every third (k−1, k+1:
    // no velocity in two differences, so that the pairs' errors are independent for the
    // σ, which is then that of the subset's rotation: conservative for all pairs').
    let fit = |lag_s: f64, step: usize| -> Option<(f64, f64, f64)> {
        let mut pairs = Vec::new();
        for w in fixes.windows(3).step_by(step) {
            let (t0, t1) = (w[0].0 as f64, w[2].0 as f64);
            let dt = (t1 - t0) * 1e-6;
            if !(dt > 0.0 && dt <= 2.5) {
                continue;
            }
            let a = [(w[2].1[0] - w[0].1[0]) / dt, (w[2].1[1] - w[0].1[1]) / dt];
            let (i0, i1) = (idx(t0 - lag_s * 1e6), idx(t1 - lag_s * 1e6));
            // The whole interval inside the collected force.
            if i0 == 0 || i1 >= force_ne.len() || i1 < i0 + 3 {
                continue;
            }
            let n = (i1 - i0) as f64;
            let f = [(cum[i1][0] - cum[i0][0]) / n, (cum[i1][1] - cum[i0][1]) / n];
            pairs.push((a, f));
        }
        if pairs.len() < 30 {
            return None;
        }
        let ff: f64 = pairs.iter().map(|(_, f)| f[0] * f[0] + f[1] * f[1]).sum();
        let (cross, dot) = pairs.iter().fold((0.0, 0.0), |(c, d), (a, f)| {
            (c + f[0] * a[1] - f[1] * a[0], d + f[0] * a[0] + f[1] * a[1])
        });
        let d = cross.atan2(dot);
        let (cd, sd) = (d.cos(), d.sin());
        let misfit = pairs
            .iter()
            .map(|(a, f)| {
                (a[0] - (cd * f[0] - sd * f[1])).powi(2) + (a[1] - (sd * f[0] + cd * f[1])).powi(2)
            })
            .sum::<f64>()
            / pairs.len() as f64;
        // σ of δ: the residual variance per component over Σ |f_k|² (least squares).
        let sd = (misfit / 2.0 / ff).sqrt().to_degrees();
        Some((d.to_degrees(), sd, misfit))
    };
    let grid: Vec<(f64, (f64, f64, f64))> = (0..=60)
        .filter_map(|k| {
            let l = k as f64 * 0.01;
            fit(l, 1).map(|x| (l, x))
        })
        .collect();
    let (kb, (lb, (db, _, _))) = grid
        .iter()
        .enumerate()
        .min_by(|a, b| (a.1).1 .2.total_cmp(&(b.1).1 .2))
        .map(|(k, x)| (k, *x))?;
    let (_, sd, _) = fit(lb, 3)?;
    (kb > 0 && kb + 1 < grid.len()).then_some(GnssHeading {
        offset_deg: db,
        sd_deg: sd,
        latency_s: lb,
    })
}

/// Feed one replay record to an estimator (truth and airspeed rows are not inputs; a
/// barometric altitude goes in as its ISA pressure).
pub fn feed(est: &mut dyn Estimator, r: &ReplayRecord) {
    let _ = match r {
        ReplayRecord::Imu(s) => est.feed_imu(s),
        ReplayRecord::Gnss(g) => est.feed_gnss(g),
        ReplayRecord::Baro(b) => est.feed_baro(b),
        ReplayRecord::BaroAlt(b) => est.feed_baro(&common::msg::BaroSample {
            t_us: b.t_us,
            pressure_pa: common::atmosphere::isa_pressure(b.h_m),
            temp_c: None,
        }),
        ReplayRecord::Mag(m) => est.feed_mag(m),
        ReplayRecord::Truth(_) | ReplayRecord::Airspeed(_) => Ok(()),
    };
}

/// ≥ 90 % of every quantity flagged valid inside 3σ (the honesty check).
pub fn assert_honest(c: &Cell, label: &str) {
    let (inside, what) = c.honesty.expect("valid epochs");
    assert!(
        inside >= 0.9,
        "{label}: {what} {:.0} % inside 3σ",
        inside * 100.0
    );
}

/// A check of a cell against the thresholds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Check {
    /// GNSS fused within 5 s of the first usable 3-D fix.
    GnssFused,
    /// Horizontal RMS ≤ 1.5 × intact, or ≤ the receiver's own error.
    Horizontal,
    /// Roll and pitch RMS ≤ 2 × intact, or ≤ 1°.
    RollPitch,
    /// Heading RMS ≤ 3° from 20 s after first moving faster than 5 m/s.
    Heading,
    /// ≥ 90 % of the epochs flagged valid inside 3σ, for every quantity.
    Honesty,
}

impl Check {
    /// All checks.
    pub const ALL: [Check; 5] = [
        Check::GnssFused,
        Check::Horizontal,
        Check::RollPitch,
        Check::Heading,
        Check::Honesty,
    ];
    /// Short name.
    pub fn name(self) -> &'static str {
        match self {
            Check::GnssFused => "gnss",
            Check::Horizontal => "horiz",
            Check::RollPitch => "att",
            Check::Heading => "hdg",
            Check::Honesty => "3σ",
        }
    }
}

/// Ok(()) when the check passes or does not apply; Err(why) when it fails.
pub fn check(c: Check, cell: &Cell, intact: &Cell, transform: &Transform) -> Result<(), String> {
    let gnss_dropped = transform
        .drop
        .contains(&sensor_publisher::transform::Drop::Gnss);
    match c {
        Check::GnssFused => {
            if !cell.has_gnss || gnss_dropped {
                return Ok(());
            }
            match cell.gnss_s {
                Some(s) if s <= 5.0 => Ok(()),
                Some(s) => Err(format!("first GNSS fusion {s:.1} s after the first fix")),
                // The recording ended before the deadline: nothing to judge.
                None if cell.gnss_span_s.is_some_and(|d| d < 5.0) => Ok(()),
                None => Err("no GNSS fix fused".into()),
            }
        }
        Check::Horizontal => {
            let Some(base) = intact.h_rms_m else {
                return Ok(());
            };
            let limit = (1.5 * base).max(cell.receiver_h_rms_m.unwrap_or(0.0));
            match cell.h_rms_m {
                Some(x) if x <= limit => Ok(()),
                Some(x) => Err(format!("horizontal {x:.2} m > {limit:.2} m")),
                None => Err("position never valid".into()),
            }
        }
        Check::RollPitch => {
            for (name, x, b) in [
                ("roll", cell.roll_rms_deg, intact.roll_rms_deg),
                ("pitch", cell.pitch_rms_deg, intact.pitch_rms_deg),
            ] {
                let Some(b) = b else { continue };
                let limit = (2.0 * b).max(1.0);
                match x {
                    Some(x) if x <= limit => {}
                    Some(x) => return Err(format!("{name} {x:.2}° > {limit:.2}°")),
                    None => return Err(format!("{name} never valid")),
                }
            }
            Ok(())
        }
        Check::Heading => match (cell.heading_rms_deg, cell.heading_gnss) {
            (Some(x), _) if x > 3.0 => Err(format!("heading {x:.1}° > 3°")),
            // No reference heading: fails when the GNSS accelerations show the heading
            // more than 3° off at 2σ of their own precision (`heading_from_gnss`).
            (None, Some(g)) if g.offset_deg.abs() > 3.0 + 2.0 * g.sd_deg => Err(format!(
                "heading {:+.1}° ± {:.1}° from the GNSS accelerations (at {:.0} ms): > 3° at 2σ",
                g.offset_deg,
                g.sd_deg,
                g.latency_s * 1e3
            )),
            _ => Ok(()),
        },
        Check::Honesty => match cell.honesty {
            Some((f, q)) if f < 0.9 => Err(format!("{q} {:.0} % inside 3σ", f * 100.0)),
            _ => Ok(()),
        },
    }
}

fn opt(v: Option<f64>, prec: usize) -> String {
    v.map_or("–".into(), |x| format!("{x:.prec$}"))
}

/// One Markdown table row of a cell, with the failed checks.
pub fn row(rec: &str, variant: &str, tname: &str, c: &Cell, fails: &[Check]) -> String {
    let f: Vec<&str> = fails.iter().map(|c| c.name()).collect();
    format!(
        "| {rec} | {variant} | {tname} | {} | {}/{} | {} | {} | {} | {}/{} | {} | {} | {} |",
        opt(c.gnss_s, 1),
        opt(c.latency_s.map(|l| l * 1e3), 0),
        opt(c.latency_fit_s.map(|l| l * 1e3), 0),
        opt(c.h_rms_m, 2),
        opt(c.receiver_h_rms_m, 2),
        opt(c.availability.map(|x| 100.0 * x), 0),
        opt(c.roll_rms_deg, 2),
        opt(c.pitch_rms_deg, 2),
        match (c.heading_rms_deg, c.heading_gnss) {
            (None, Some(g)) => format!(
                "{:+.1}±{:.1} vs GNSS acc. ({:.0} ms)",
                g.offset_deg,
                g.sd_deg,
                g.latency_s * 1e3
            ),
            (x, _) => opt(x, 2),
        },
        c.honesty
            .map_or("–".into(), |(x, q)| format!("{:.0} % ({q})", 100.0 * x)),
        if f.is_empty() {
            "ok".into()
        } else {
            format!("**FAIL {}**", f.join(","))
        }
    )
}

/// The table header.
pub const HEADER: &str = "| recording | variant | transform | GNSS fused s | GNSS latency used/fit ms | horiz RMS m | receiver m | avail % | roll/pitch RMS ° | heading RMS ° (20 s in motion) | min 3σ honesty | checks |\n|---|---|---|---|---|---|---|---|---|---|---|---|";
