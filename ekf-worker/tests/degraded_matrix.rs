//! The degraded-input matrix (issue "estimators on real recordings"): every recording
//! available — the real logs in `../shared/data` and `ground-station/tests/data`, and
//! simulator runs (circuit, car, fixed-wing with a 10 Hz IMU, circuit with consumer-grade
//! MEMS) — intact and under each input transform of
//! `sensor_publisher::transform::matrix()` (accuracies, `vd`, the whole velocity, `nsv` stripped;
//! magnetometer, barometer dropped; IMU at 50 and 10 Hz; +3 °/s gyro bias; GNSS 0.2 s
//! late; GNSS at 1 Hz), through every estimator variant built in. Checks per cell
//! (`degraded_support::check`): GNSS fused within 5 s, horizontal RMS ≤ 1.5 × intact (or
//! ≤ the receiver's own error), roll/pitch ≤ 2 × intact (or ≤ 1°), heading ≤ 3° from
//! 20 s in motion, ≥ 90 % of the epochs flagged valid inside 3σ. The octocopter log's
//! reference heading is its 2015 firmware's magnetometer heading, 12–17° from its own
//! GNSS accelerations (EQUATIONS.md §9): it is not used; that recording's heading is
//! checked against the GNSS accelerations instead, to their precision (±4.4° 1σ there;
//! `degraded_support::heading_from_gnss`).
//!
//! ```text
//! cargo test --workspace --features ekf-worker/px4 --test degraded_matrix \
//!     degraded_input_matrix_full_table -- --include-ignored --nocapture
//! ```
//!
//! `degraded_input_matrix` (CI) runs short recordings (40 s of each simulator scenario,
//! the first 40 s of each real log) and asserts every check that the current filters
//! meet; the cells they fail are listed in [`PENDING`] — known bugs, each to be removed
//! from the list when fixed (the test says when a listed cell passes). The full table on
//! whole recordings is the command above (5–10 s after the build).
//!
//! (`UAVNAV_MATRIX_STRICT=1` makes the CI test assert the pending cells too.)

#[path = "degraded_support/mod.rs"]
mod degraded_support;

use degraded_support::{
    assert_honest, check, recordings, row, run, Cell, Check, Recording, HEADER,
};
use sensor_publisher::sim::{ScenarioKind, SensorGrade};
use sensor_publisher::transform::{self, Transform};

/// A simulator recording at the matrix's seed (7).
fn sim(name: &str, kind: ScenarioKind, grade: SensorGrade, secs: f64) -> Recording {
    degraded_support::simulated(name, kind, grade, 7, secs)
}

/// Cells the current filters fail, as `(recording, variant, transform, check)`; `*`
/// matches any transform. Known bugs, not accepted results: measured on the filters of
/// this commit (40 s recordings) and listed so that the fixes can be tracked cell by
/// cell; the test reports a listed cell that passes, so it can be removed.
const PENDING: &[(&str, &str, &str, &str)] = &[
    ("fmu-v5", "thesis", "gnss-1hz", "horiz"),
    ("fmu-v5", "thesis", "imu-10hz", "att"),
    ("sim car", "thesis", "*", "3σ"),
    ("sim car", "thesis", "gnss+0.2s", "horiz"),
    ("sim car", "thesis", "gnss-1hz", "hdg"),
    // 40 s: the uncalibrated magnetometer waits for the GNSS heading (`mag_wait_dev_ut`),
    // which the yaw bank gives at 28 s; until then the position is the 0.2 s late
    // receiver's during the take-off (1.42 m against 1.5 × 0.90 m; the whole 120 s pass).
    ("sim circuit consumer", "eskf", "gnss+0.2s", "horiz"),
    ("sim circuit consumer", "thesis", "gnss+0.2s", "horiz"),
    ("sim circuit", "thesis", "gnss+0.2s", "horiz"),
    ("sim fixed-wing", "thesis", "*", "3σ"),
    ("sim fixed-wing", "thesis", "*", "hdg"),
    ("sim fixed-wing", "thesis", "gnss+0.2s", "horiz"),
    ("sim fixed-wing", "thesis", "gnss-1hz", "horiz"),
    ("sitl-mission", "eskf", "gnss-1hz", "horiz"),
    // A receiver with no velocity at all (`no-vel`): each variant gets one velocity per
    // second from the positions (`estimator::VelocityFromPositions`, valid half a second
    // before the fix; the eskf and the thesis filter predict it back, EKF2 cannot), and the
    // simulator's receiver has 0.54 m of white noise per fix, so the velocity is good to
    // 0.6–0.8 m/s only: the position is near the receiver's own, not better.
    ("sitl-mission", "thesis", "no-vel", "horiz"),
    ("sitl-mission", "eskf", "no-vel", "horiz"),
    ("sitl-mission", "px4", "no-vel", "horiz"),
    ("fmu-v5", "thesis", "no-vel", "horiz"),
    ("fmu-v5", "px4", "no-vel", "gnss"),
    ("fmu-v5", "px4", "no-vel", "horiz"),
    ("sim circuit", "thesis", "no-vel", "horiz"),
    ("sim circuit", "px4", "no-vel", "horiz"),
    ("sim car", "thesis", "no-vel", "horiz"),
    // The pull-away with the heading not yet known (held at its start, 100° off, until the
    // course of the 1 Hz velocity from the positions passes 8 m/s) turns the tilt 10–12°
    // (roll/pitch 4.2° RMS in 40 s); since the start at rest learns the gyro biases, the
    // heading is right (3.00 → 1.27° over 120 s) and the pitch spike a little larger.
    ("sim car", "thesis", "no-vel", "att"),
    ("sim car", "eskf", "no-vel", "horiz"),
    ("sim car", "px4", "no-vel", "horiz"),
    ("sim fixed-wing", "thesis", "no-vel", "horiz"),
    ("sim fixed-wing", "thesis", "no-vel", "att"),
    ("sim fixed-wing", "eskf", "no-vel", "horiz"),
    ("sim fixed-wing", "eskf", "no-vel", "hdg"),
    ("sim fixed-wing", "px4", "no-vel", "horiz"),
    ("sim circuit consumer", "thesis", "no-vel", "horiz"),
    ("sim circuit consumer", "eskf", "no-vel", "3σ"),
    ("sim circuit consumer", "px4", "no-vel", "horiz"),
    // The `px4` variant (built with `--features px4`; CI runs it in `px4_sim` only): EKF2
    // vouches for headings it does not have (the consumer unit's magnetometer is refused
    // by the field-strength check now, and these 40 s hold only its take-off, where EKF2
    // resets its yaw to its bank at 1.5 m/s and its σ shrinks faster than the error: 8°
    // off at σ 2.5° ten seconds on; 95 % inside 3σ over the whole 120 s; without a heading
    // at rest its position also starts late there, so +3 °/s and 1 Hz fixes read 1.3–3.2
    // m over the take-off), does not model a 0.2 s late receiver, and never aligns a
    // heading without a magnetometer on the SITL and fmu-v5 logs, which barely move.
    // auav-2016 has no receiver to confirm a rest (`RestDetector` in src/px4.rs), so EKF2
    // never learns the +3 °/s there.
    ("auav-2016 (att)", "px4", "gyro+3dps", "3σ"),
    ("auav-2016 (att)", "px4", "gyro+3dps", "att"),
    ("fmu-v5", "px4", "no-mag", "horiz"),
    ("sim car", "px4", "*", "3σ"),
    ("sim car", "px4", "gnss+0.2s", "horiz"),
    ("sim circuit consumer", "px4", "*", "3σ"),
    ("sim circuit consumer", "px4", "gyro+3dps", "horiz"),
    ("sim circuit consumer", "px4", "gnss-1hz", "horiz"),
    // 1.06 m against 1.5 × 0.70 m.
    ("px4-octo-2015", "px4", "no-acc", "horiz"),
    ("sim circuit consumer", "px4", "gnss+0.2s", "horiz"),
    ("sim circuit", "px4", "gnss+0.2s", "horiz"),
    ("sim fixed-wing", "px4", "gnss+0.2s", "horiz"),
    ("sitl-mission", "px4", "no-mag", "horiz"),
    // 1 Hz fixes on the SITL's near-perfect receiver (1.5 cm RMS): a few millimetres over
    // 1.5 × the intact run's 1 cm.
    ("sitl-mission", "px4", "gnss-1hz", "horiz"),
];

fn pending(rec: &str, variant: &str, tname: &str, c: Check) -> bool {
    PENDING.iter().any(|(r, v, t, k)| {
        *r == rec && *v == variant && (*t == tname || *t == "*") && *k == c.name()
    })
}

struct Result1 {
    rec: String,
    variant: String,
    tname: &'static str,
    cell: Cell,
    fails: Vec<(Check, String)>,
}

fn run_matrix(recs: &[Recording]) -> Vec<Result1> {
    let transforms = transform::matrix();
    let variants = ekf_worker::registry::variants();
    // Jobs: (recording, transform index); each job runs every variant.
    let jobs: Vec<(usize, usize)> = (0..recs.len())
        .flat_map(|r| (0..transforms.len()).map(move |t| (r, t)))
        .collect();
    let next = std::sync::atomic::AtomicUsize::new(0);
    let out = std::sync::Mutex::new(Vec::<(usize, usize, usize, Cell)>::new());
    let threads = std::thread::available_parallelism().map_or(2, |n| n.get().min(4));
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| loop {
                let j = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let Some(&(ri, ti)) = jobs.get(j) else { break };
                let (recs_t, _) = transforms[ti]
                    .1
                    .apply(&recs[ri].records)
                    .expect("transform");
                for (vi, v) in variants.iter().enumerate() {
                    let c = run(v, &recs_t);
                    out.lock().unwrap().push((ri, ti, vi, c));
                }
            });
        }
    });
    let mut cells = out.into_inner().unwrap();
    cells.sort_by_key(|(r, t, v, _)| (*r, *v, *t));
    let mut res = Vec::new();
    for &(ri, ti, vi, c) in &cells {
        let intact = cells
            .iter()
            .find(|(r, t, v, _)| *r == ri && *t == 0 && *v == vi)
            .map(|x| x.3)
            .unwrap_or_default();
        let tr: &Transform = &transforms[ti].1;
        let fails = Check::ALL
            .iter()
            .filter_map(|k| check(*k, &c, &intact, tr).err().map(|e| (*k, e)))
            .collect();
        res.push(Result1 {
            rec: recs[ri].name.clone(),
            variant: variants[vi].to_string(),
            tname: transforms[ti].0,
            cell: c,
            fails,
        });
    }
    res
}

fn table(res: &[Result1]) -> String {
    let mut s = String::from(HEADER);
    for r in res {
        let f: Vec<Check> = r.fails.iter().map(|x| x.0).collect();
        s.push('\n');
        s.push_str(&row(&r.rec, &r.variant, r.tname, &r.cell, &f));
    }
    s
}

/// Assert the cells; returns (failures outside PENDING, pending cells now passing).
fn judge(res: &[Result1], strict: bool) -> (Vec<String>, Vec<String>) {
    let mut bad = Vec::new();
    for r in res {
        for (c, why) in &r.fails {
            if strict || !pending(&r.rec, &r.variant, r.tname, *c) {
                bad.push(format!(
                    "{} / {} / {}: {} — {why}",
                    r.rec,
                    r.variant,
                    r.tname,
                    c.name()
                ));
            }
        }
    }
    let mut fixed = Vec::new();
    for (rec, v, t, k) in PENDING {
        let still = res.iter().any(|r| {
            r.rec == *rec
                && r.variant == *v
                && (*t == "*" || r.tname == *t)
                && r.fails.iter().any(|(c, _)| c.name() == *k)
        });
        let present = res.iter().any(|r| r.rec == *rec && r.variant == *v);
        if present && !still {
            fixed.push(format!("{rec} / {v} / {t} / {k}"));
        }
    }
    (bad, fixed)
}

#[test]
fn degraded_input_matrix() {
    let t0 = std::time::Instant::now();
    let recs = recordings(40.0, Some(40.0));
    let t_rec = t0.elapsed().as_secs_f64();
    let res = run_matrix(&recs);
    println!("{}", table(&res));
    println!(
        "{} cells in {:.1} s (recordings {:.1} s)",
        res.len(),
        t0.elapsed().as_secs_f64(),
        t_rec
    );
    let strict = std::env::var("UAVNAV_MATRIX_STRICT").is_ok_and(|v| v == "1");
    let (bad, fixed) = judge(&res, strict);
    if !fixed.is_empty() {
        println!(
            "pending cells that now pass (remove them from PENDING):\n  {}",
            fixed.join("\n  ")
        );
    }
    assert!(
        bad.is_empty(),
        "{} failing cells:\n  {}",
        bad.len(),
        bad.join("\n  ")
    );
}

#[test]
#[ignore = "full table on whole recordings: run with --ignored --nocapture"]
fn degraded_input_matrix_full_table() {
    let t0 = std::time::Instant::now();
    let recs = recordings(120.0, None);
    let res = run_matrix(&recs);
    println!("{}", table(&res));
    let (bad, _) = judge(&res, true);
    println!(
        "{} cells, {} failed checks, {:.1} s",
        res.len(),
        bad.len(),
        t0.elapsed().as_secs_f64()
    );
    for b in &bad {
        println!("FAIL {b}");
    }
}

/// A car with consumer-grade MEMS (raw gyro biases 2.9, −3.6, 4.0 °/s: 6.1 °/s in norm;
/// accelerometer biases to 0.5 m/s² and 3 % scale, so at rest |f| reads 0.7 m/s² off
/// gravity) and no magnetometer, standing 11 s before it drives off. Two bugs this
/// caught: the alignment took neither for rest (its limits were 0.1 rad/s on the mean
/// rate's norm and 0.5 m/s² on |f| − g), so the biases went unestimated and the tilt
/// drifted 3 °/s; and the yaw estimator bank's heading was taken at rest, where its
/// weights follow its references' tilt drift: heading vouched for 130° off, 101° RMS
/// over the run. Then the same with +3, −2, +4 °/s more (5.9, −5.6, 7.8 °/s: a raw part
/// warmed up, or knocked): a rate above 2.5 × the bias prior σ on a horizontal axis was
/// taken for a rotation, so the car levelled "in motion" with the bias unknown and the
/// tilt ran off at 6 °/s while it stood still (roll 31° RMS, heading 106°, 1 % inside
/// 3σ). It is a bias when the specific force did not turn with it.
#[test]
fn consumer_car_without_magnetometer_levels_at_rest_and_finds_heading_in_motion() {
    let rec = sim(
        "car consumer",
        ScenarioKind::Car,
        SensorGrade::Consumer,
        60.0,
    );
    for (transform, extra_dps) in [
        ("drop=mag", [0.0; 3]),
        ("drop=mag;gyro_bias_dps=3,-2,4", [3.0, -2.0, 4.0]),
    ] {
        consumer_car_at_rest_then_driving(&rec, transform, extra_dps);
    }
}

fn consumer_car_at_rest_then_driving(rec: &Recording, transform: &str, extra_dps: [f64; 3]) {
    use common::msg::NavFlags;
    use common::replay::ReplayRecord;
    let recs = degraded_support::transformed(rec, transform);
    let mut e = ekf_worker::registry::create("eskf", "car").unwrap();
    let mut at_rest = None;
    for r in &recs {
        match r {
            ReplayRecord::Imu(x) => drop(e.feed_imu(x)),
            ReplayRecord::Gnss(x) => drop(e.feed_gnss(x)),
            ReplayRecord::Baro(x) => drop(e.feed_baro(x)),
            ReplayRecord::Truth(tr) if tr.t_us >= 10_000_000 && at_rest.is_none() => {
                let speed = tr.vn.unwrap().hypot(tr.ve.unwrap());
                assert!(speed < 0.1, "the car moves at 10 s ({speed} m/s)");
                at_rest = Some((e.state(), *tr));
            }
            _ => {}
        }
    }
    let (s, tr) = at_rest.unwrap();
    assert!(
        !s.flags.has(NavFlags::HEADING_VALID),
        "heading vouched for at rest without a magnetometer: {}° (σ {}°), truth {}°",
        s.yaw_deg,
        s.sigma.att_rad[2].to_degrees(),
        tr.yaw_deg.unwrap()
    );
    let bg_dps = s.gyro_bias_rad_s.map(f64::to_degrees);
    for (i, (b, raw)) in bg_dps.iter().zip([2.9, -3.6, 4.0]).enumerate() {
        let truth = raw + extra_dps[i];
        assert!(
            (b - truth).abs() < 0.5,
            "{transform}: gyro bias axis {i}: {b} °/s estimated at rest, raw {truth} °/s"
        );
    }
    for (est, truth, sd, name) in [
        (s.roll_deg, tr.roll_deg.unwrap(), s.sigma.att_rad[0], "roll"),
        (
            s.pitch_deg,
            tr.pitch_deg.unwrap(),
            s.sigma.att_rad[1],
            "pitch",
        ),
    ] {
        let err = degraded_support::wrap_deg(est - truth);
        assert!(
            s.flags.has(NavFlags::ATTITUDE_VALID) && err.abs() <= 3.0 * sd.to_degrees(),
            "{transform}: {name} at rest {err}° off, σ {}°",
            sd.to_degrees()
        );
    }
    let c = degraded_support::run("eskf", &recs);
    println!("{}", row(&rec.name, "eskf", transform, &c, &[]));
    let hdg = c.heading_rms_deg.unwrap();
    assert!(
        hdg <= 3.0,
        "{transform}: heading {hdg}° RMS from 20 s in motion"
    );
    assert_honest(&c, transform);
    assert!(c.gnss_s.unwrap() <= 5.0);
}

/// The held-out car's receiver on the consumer car, the recording cut to start while it
/// accelerates from 12 to 14 m/s (15 s in): straight driving looks like rest to the IMU,
/// so the alignment levelled on the mean specific force, which held the acceleration,
/// and vouched for the tilt at rest's 1.5°: pitch 13–17° off while flagged valid for the
/// 14 s until a heading was found (pitch 8.0° RMS; roll and pitch inside 3σ in 87 % of
/// their valid epochs). Now the receiver's motion during the window keeps the gyro
/// bias from the mean rate (no turn) but puts the acceleration into the tilt's σ and
/// applies no zero velocity: 100 % inside 3σ, pitch 2.2° RMS. The heading found in
/// motion afterwards was 4.05° RMS with yaw 83 % inside 3σ (−9° at σ 2.7° through the
/// first turn, the 0.2 s latency not yet fitted) and the horizontal 1.83 m against the
/// receiver's 1.46 m; with the latency state (EQUATIONS.md §16) 1.95°, 100 %, 1.25 m.
#[test]
fn consumer_car_starting_in_motion_levels_with_an_honest_tilt() {
    use common::msg::NavFlags;
    use common::replay::ReplayRecord;
    let rec = sim(
        "car consumer",
        ScenarioKind::Car,
        SensorGrade::Consumer,
        75.0,
    );
    let mut recs =
        degraded_support::transformed(&rec, "strip=acc,vd,nsv;drop=mag,baro;gnss_delay_s=0.2");
    let t0 = recs[0].t_us() + 15_000_000;
    recs.retain(|r| r.t_us() >= t0);
    let mut e = ekf_worker::registry::create("eskf", "car").unwrap();
    let (mut valid, mut inside) = (0u32, 0u32);
    for r in &recs {
        match r {
            ReplayRecord::Imu(x) => drop(e.feed_imu(x)),
            ReplayRecord::Gnss(x) => drop(e.feed_gnss(x)),
            ReplayRecord::Truth(tr) => {
                let s = e.state();
                if !s.flags.has(NavFlags::ATTITUDE_VALID) {
                    continue;
                }
                for (est, truth, sd) in [
                    (s.roll_deg, tr.roll_deg.unwrap(), s.sigma.att_rad[0]),
                    (s.pitch_deg, tr.pitch_deg.unwrap(), s.sigma.att_rad[1]),
                ] {
                    valid += 1;
                    let err = degraded_support::wrap_deg(est - truth);
                    inside += u32::from(err.abs() <= 3.0 * sd.to_degrees());
                }
            }
            _ => {}
        }
    }
    let frac = f64::from(inside) / f64::from(valid.max(1));
    println!("roll/pitch inside 3σ: {inside} of {valid} valid epochs");
    assert!(valid > 500, "{valid} valid roll/pitch epochs");
    assert!(
        frac >= 0.9,
        "roll/pitch inside 3σ in {:.0} % of the valid epochs",
        frac * 100.0
    );
    let c = degraded_support::run("eskf", &recs);
    println!(
        "{}",
        row("car consumer, from 15 s", "eskf", "held-out", &c, &[])
    );
    let (r, p) = (c.roll_rms_deg.unwrap(), c.pitch_rms_deg.unwrap());
    assert!(r <= 2.5 && p <= 2.5, "roll/pitch {r}/{p}° RMS");
    assert!(c.gnss_s.unwrap() <= 5.0);
    let (h, rx) = (c.h_rms_m.unwrap(), c.receiver_h_rms_m.unwrap());
    assert!(h <= rx, "horizontal {h} m against the receiver's {rx} m");
    let hdg = c.heading_rms_deg.unwrap();
    assert!(hdg <= 3.0, "heading {hdg}° RMS");
    assert_honest(&c, "in-motion start");
}

/// The held-out fixed-wing's inputs with a late receiver: consumer MEMS point-sampled at
/// 10 Hz (autopilot telemetry), no magnetometer, no accuracies or vertical velocity, fixes
/// stamped 0.2 s after their time of validity (120 s). The windowed fit cannot integrate
/// a 10 Hz IMU; the latency state finds the delay from the fixes themselves. Before it:
/// horizontal 3.95 m against the receiver's 2.51 m (the fixes fused 0.2 s late at 20 m/s);
/// with it 0.20 s found, 1.42 m, heading 0.72° RMS.
#[test]
fn a_late_receiver_behind_a_telemetry_rate_imu_is_found_by_the_latency_state() {
    let rec = sim(
        "fw consumer",
        ScenarioKind::FixedWing,
        SensorGrade::Consumer,
        120.0,
    );
    let c = run_transformed(
        &rec,
        "eskf",
        "strip=acc,vd;drop=mag;imu_sampled_hz=10;gnss_delay_s=0.2",
        2.5,
    );
    assert_eq!(c.latency_fit_s, None, "the windowed fit needs a faster IMU");
    let l = c.latency_s.expect("latency in use");
    assert!((l - 0.2).abs() <= 0.04, "latency {l} s");
    let (h, rx) = (c.h_rms_m.unwrap(), c.receiver_h_rms_m.unwrap());
    assert!(h <= rx, "horizontal {h} m against the receiver's {rx} m");
    assert!(c.heading_rms_deg.unwrap() <= 3.0);
    assert_honest(&c, "late receiver, 10 Hz IMU");
}

/// The held-out car of the issue, on the simulator: a car without magnetometer or
/// barometer, a receiver that reports fix type and position/velocity only (no
/// accuracies, satellites or vertical velocity) and stamps fixes 0.2 s late, raw gyro
/// biases +4/−3/+2 °/s on top of the thesis unit's (120 s). Before: the latency fit was
/// fed while the heading was unknown and found 0.38 s (horizontal 3.4 m against the
/// receiver's 2.08 m); with the fit gated, 1.31 m and heading 1.91° (yaw 94 % inside
/// 3σ); with the unconfirmed latency in the GNSS velocity noise as well, 0.98 m, 1.26°,
/// 100 %.
#[test]
fn car_with_a_late_receiver_without_accuracies_or_magnetometer() {
    let rec = sim("car", ScenarioKind::Car, SensorGrade::Thesis, 120.0);
    let recs = degraded_support::transformed(
        &rec,
        "strip=acc,vd,nsv;drop=mag,baro;gyro_bias_dps=4,-3,2;gnss_delay_s=0.2",
    );
    let c = degraded_support::run("eskf", &recs);
    println!("{}", row("car, late receiver", "eskf", "held-out", &c, &[]));
    let fit = c.latency_fit_s.expect("latency fitted");
    assert!((fit - 0.2).abs() < 0.03, "latency fit {fit} s");
    let (h, rx) = (c.h_rms_m.unwrap(), c.receiver_h_rms_m.unwrap());
    assert!(h <= rx, "horizontal {h} m against the receiver's {rx} m");
    let hdg = c.heading_rms_deg.unwrap();
    assert!(hdg <= 3.0, "heading {hdg}° RMS");
    assert_honest(&c, "late receiver");
    assert!(c.gnss_s.unwrap() <= 5.0);
}

/// The heading check of recordings without a reference heading
/// (`degraded_support::heading_from_gnss`) on a synthetic vehicle accelerating in north
/// and east: the resolved specific force turned by a 4° heading error, fixes at 5 Hz
/// stamped 0.2 s late with 0.1 m/s of noise. It finds the 4° and the 0.2 s, and a σ that
/// covers the error.
#[test]
fn heading_against_the_gnss_accelerations_finds_a_heading_error_and_the_latency() {
    let (w1, w2, amp) = (0.7_f64, 0.45_f64, 1.0_f64);
    let acc = |t: f64| [amp * (w1 * t).sin(), amp * (w2 * t + 1.0).cos()];
    let vel = |t: f64| [-amp / w1 * (w1 * t).cos(), amp / w2 * (w2 * t + 1.0).sin()];
    let err = 4.0_f64.to_radians();
    let mut force = Vec::new();
    for k in 0..12_000u64 {
        let t = k as f64 * 0.01;
        let a = acc(t);
        // The estimator's heading is `err` too high: its resolved force is turned by −err.
        let (c, s) = (err.cos(), err.sin());
        force.push((k * 10_000, [c * a[0] + s * a[1], -s * a[0] + c * a[1]]));
    }
    let mut seed = 12345u64;
    let mut noise = || {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 0.1 * 12f64.sqrt()
    };
    let fixes: Vec<(u64, [f64; 2])> = (1..590u64)
        .map(|k| {
            let tv = k as f64 * 0.2;
            let v = vel(tv);
            (k * 200_000 + 200_000, [v[0] + noise(), v[1] + noise()])
        })
        .collect();
    let g = degraded_support::heading_from_gnss(&force, &fixes).expect("fitted");
    assert!(
        (g.latency_s - 0.2).abs() <= 0.02,
        "latency {} s",
        g.latency_s
    );
    assert!(
        (g.offset_deg - 4.0).abs() <= 3.0 * g.sd_deg.max(0.1),
        "{g:?}"
    );
    assert!(g.sd_deg < 2.0, "{g:?}");
}

/// The scorer compares a state with the reference at the state's own time: between two
/// rows, each group of fields from the two nearest rows that have it (yaw across ±180°);
/// a group the scored row lacks stays empty.
#[test]
fn the_reference_is_taken_at_the_states_time() {
    let row = |t_us: u64, roll: f64, yaw: f64, lat: Option<f64>| common::replay::Truth {
        t_us,
        lat_deg: lat,
        lon_deg: lat.map(|_| 14.0),
        h_m: None,
        vn: None,
        ve: None,
        vd: None,
        roll_deg: Some(roll),
        pitch_deg: Some(0.0),
        yaw_deg: Some(yaw),
    };
    let hist: std::collections::VecDeque<_> = [
        row(0, 0.0, 350.0, Some(50.0)),
        row(50_000, 5.0, 355.0, None),
        row(100_000, 10.0, 10.0, Some(50.001)),
    ]
    .into_iter()
    .collect();
    let r = degraded_support::reference_at(&hist, 75_000).unwrap();
    assert!((r.roll_deg.unwrap() - 7.5).abs() < 1e-9);
    assert!((degraded_support::wrap_deg(r.yaw_deg.unwrap()) - 2.5).abs() < 1e-9);
    // Position from the rows at 0 and 100 ms (the 50 ms row has none).
    assert!((r.lat_deg.unwrap() - 50.00075).abs() < 1e-9);
    assert_eq!(r.h_m, None);
    // Not older than the newest row: the row itself; older than every row: nothing.
    assert_eq!(
        degraded_support::reference_at(&hist, 100_000)
            .unwrap()
            .roll_deg,
        Some(10.0)
    );
    let short: std::collections::VecDeque<_> = hist.iter().skip(1).copied().collect();
    assert!(degraded_support::reference_at(&short, 10_000)
        .unwrap()
        .roll_deg
        .is_none());
}

/// A receiver that reports positions only (an NMEA `GGA` stream: no velocity, no
/// accuracies, no satellite count), on the simulated car without magnetometer or
/// barometer (120 s). The yaw estimator bank needs a velocity: without one the heading
/// was never found (98.7° RMS from 20 s in motion), the position 5.74 m RMS against the
/// receiver's 0.97 m with 78 % of it inside 3σ. With a velocity from the positions (one
/// per second, valid half a second before its fix and predicted back to it): 0.95 m,
/// heading 0.94°, 100 %.
#[test]
fn a_receiver_without_velocity_gets_one_from_its_positions() {
    let rec = sim("car", ScenarioKind::Car, SensorGrade::Thesis, 120.0);
    let recs = degraded_support::transformed(&rec, "strip=vel,acc,nsv;drop=mag,baro");
    let c = degraded_support::run("eskf", &recs);
    println!("{}", row("car, positions only", "eskf", "no-vel", &c, &[]));
    let (h, rx) = (c.h_rms_m.unwrap(), c.receiver_h_rms_m.unwrap());
    assert!(h <= rx, "horizontal {h} m against the receiver's {rx} m");
    let hdg = c.heading_rms_deg.unwrap();
    assert!(hdg <= 3.0, "heading {hdg}° RMS");
    assert_honest(&c, "positions only");
}

/// The `thesis` filter behind a receiver that stamps its fixes 0.2 s late, on the
/// simulated car (120 s). The filter starts with the heading of the first fixes' course
/// (σ `init_sigma_yaw`) and fed the latency fit from the start: the windows resolved with
/// that heading found 90 ms and the position stayed 3.73 m RMS from the truth against
/// the receiver's 2.08 m. Fed only once the heading σ is below 3° (as the eskf's), the
/// fit finds 0.22 s: 1.69 m.
#[test]
fn thesis_fits_a_late_receiver_once_its_heading_is_known() {
    let rec = sim("car", ScenarioKind::Car, SensorGrade::Thesis, 120.0);
    let recs = degraded_support::transformed(&rec, "gnss_delay_s=0.2");
    let c = degraded_support::run("thesis", &recs);
    println!(
        "{}",
        row("car, late receiver", "thesis", "gnss+0.2s", &c, &[])
    );
    let fit = c.latency_fit_s.expect("latency fitted");
    assert!((fit - 0.2).abs() <= 0.03, "latency fit {fit} s");
    assert_eq!(c.latency_s, Some(fit), "the fit is applied");
    let (h, rx) = (c.h_rms_m.unwrap(), c.receiver_h_rms_m.unwrap());
    assert!(h <= rx, "horizontal {h} m against the receiver's {rx} m");
    assert_honest(&c, "thesis, late receiver");
}

/// The `thesis` filter holds the latency its fit decided while later windows disagree:
/// it followed `LatencyFit::estimate_nonzero`, which is `None` whenever a window lands
/// 10 ms off the last, so on the consumer circuit 0.2 s late the latency applied fell
/// back to 0 (the whole 0.2 s, 9 m at 45 m/s) between decisions — 20 fixes — and ended the file at 0
/// with the fit at 0.33 s.
#[test]
fn thesis_holds_a_fitted_latency_between_decisions() {
    let rec = sim(
        "circuit consumer",
        ScenarioKind::Circuit,
        SensorGrade::Consumer,
        120.0,
    );
    let recs = degraded_support::transformed(&rec, "gnss_delay_s=0.2");
    let mut e = ekf_worker::registry::create("thesis", "late").unwrap();
    let (mut applied, mut dropped) = (None, 0);
    for r in &recs {
        degraded_support::feed(e.as_mut(), r);
        if let common::replay::ReplayRecord::Gnss(_) = r {
            let l = e.gnss_report().latency_s.unwrap_or(0.0);
            if l > 0.0 {
                applied = Some(l);
            } else if applied.is_some() {
                dropped += 1;
            }
        }
    }
    let l = applied.expect("a latency applied");
    assert!(l >= 0.15, "latency applied {l} s");
    assert_eq!(dropped, 0, "fixes at latency 0 after {l} s was applied");
}

/// The `thesis` filter behind a receiver that reports no velocity at all, on the
/// consumer circuit (raw gyro biases to 4 °/s, 120 s). The first fix has no velocity, so
/// the filter started in motion: no gyro bias from the mean rate at rest, the heading
/// drifting 3.7 °/s while it stood, then aligned and vouched for 15–25° off at σ 2°
/// (12.7° RMS, 4 % inside 3σ). Now the start waits for the velocity from the positions
/// and takes it for rest within 3σ of its noise: heading 1.1°, ≥ 90 % inside 3σ.
#[test]
fn thesis_starts_at_rest_behind_a_receiver_without_velocity() {
    let rec = sim(
        "circuit consumer",
        ScenarioKind::Circuit,
        SensorGrade::Consumer,
        120.0,
    );
    let recs = degraded_support::transformed(&rec, "strip=vel");
    let c = degraded_support::run("thesis", &recs);
    println!(
        "{}",
        row("circuit consumer, no velocity", "thesis", "no-vel", &c, &[])
    );
    let hdg = c.heading_rms_deg.expect("heading");
    assert!(hdg <= 3.0, "heading {hdg}° RMS");
    assert_honest(&c, "thesis, no velocity");
}

/// A receiver 0.2 s late whose latency the user gives (`gnss_delay_s`), on the simulated
/// circuit (engine vibration on the IMU, 45 m/s). The thesis filter predicted each fix
/// forward with one IMU sample's acceleration, whose vibration the 10 Hz fixes met at a
/// fixed phase: its velocity sat 1.3 m/s off (120 s: 6.4 m, 8 m north, 29 % inside 3σ;
/// these 70 s: 4.7 m, 51 %). With the acceleration's mean over about a latency: 0.81 m.
#[test]
fn thesis_predicts_a_late_fix_forward_with_the_mean_acceleration() {
    let rec = sim("circuit", ScenarioKind::Circuit, SensorGrade::Thesis, 70.0);
    let recs = degraded_support::transformed(&rec, "gnss_delay_s=0.2");
    use ekf_worker::estimator::ParamValue;
    let mut est = ekf_worker::registry::create("thesis", "late").unwrap();
    est.set_param("gnss_delay_s", ParamValue::F64(0.2)).unwrap();
    est.set_param("gnss_delay_auto", ParamValue::Bool(false))
        .unwrap();
    let c = degraded_support::run_estimator(est, &recs);
    println!(
        "{}",
        row("circuit, 0.2 s given", "thesis", "gnss+0.2s", &c, &[])
    );
    assert_eq!(c.latency_s, Some(0.2), "the user's latency is used");
    let (h, rx) = (c.h_rms_m.unwrap(), c.receiver_h_rms_m.unwrap());
    assert!(h <= 1.5, "horizontal {h} m (receiver {rx} m)");
    assert_honest(&c, "thesis, late receiver, latency given");
}

/// A telemetry-rate IMU: the fmu-v5 log point-sampled at 10 Hz (`imu_sampled_hz=10`,
/// as an autopilot streams `RAW_IMU`), its vibration and rotation between rows aliased
/// into them. With the configured noise densities the filter trusted those rows: roll
/// 14.3° RMS, horizontal 39.7 m, 56 % of the roll epochs inside 3σ (the issue's held-out
/// fixed-wing: 8.8°/8.5°, 17–31 %). The measured noise (`imu_noise_auto`, EQUATIONS.md
/// §10) reads 370 × the gyro's configured density there and is used.
#[test]
fn point_sampled_telemetry_imu_at_10_hz() {
    let gs = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../ground-station/tests/data/px4-fmu-v5-sample-small.ulg");
    let rec = degraded_support::ulog(&gs, "fmu-v5", None);
    let c = run_transformed(&rec, "eskf", "imu_sampled_hz=10", 4.0);
    let h = c.h_rms_m.unwrap();
    assert!(h <= 2.0, "horizontal {h} m");
}

/// The held-out fixed-wing's inputs on consumer MEMS: autopilot telemetry point-sampled
/// at 10 Hz, no magnetometer, no accuracies, no vertical velocity (120 s). It read 29.5 m,
/// roll/pitch 6.6/5.8°, heading 13.9° and 55 % of the yaw epochs inside 3σ — because the
/// simulator's consumer grade replaced the autopilot's 5 Hz filter by the parts' 98/218 Hz,
/// so the 100 Hz motor vibration aliased onto the 10 Hz rows as a slow false acceleration
/// that the accelerometer bias chased. With the filter kept: 0.78 m, 2.17/1.20° (the raw
/// 0.5 m/s² y bias tilts the start by 2.9° until the turns make it observable), 0.78°.
#[test]
fn consumer_fixed_wing_telemetry_at_10_hz_without_magnetometer() {
    let rec = sim(
        "fixed-wing consumer",
        ScenarioKind::FixedWing,
        SensorGrade::Consumer,
        120.0,
    );
    let c = run_transformed(&rec, "eskf", "strip=acc,vd;drop=mag;imu_sampled_hz=10", 2.5);
    let (h, hdg) = (c.h_rms_m.unwrap(), c.heading_rms_deg.unwrap());
    assert!(h <= 5.0, "horizontal {h} m");
    assert!(hdg <= 5.0, "heading {hdg}° RMS");
}

/// Run `variant` on `rec` under `transform`, print its row, and assert roll and pitch
/// RMS ≤ `att_deg` and ≥ 90 % of every valid quantity inside 3σ.
fn run_transformed(rec: &Recording, variant: &str, transform: &str, att_deg: f64) -> Cell {
    let recs = degraded_support::transformed(rec, transform);
    let c = degraded_support::run(variant, &recs);
    println!("{}", row(&rec.name, variant, transform, &c, &[]));
    let (r, p) = (c.roll_rms_deg.unwrap(), c.pitch_rms_deg.unwrap());
    assert!(r <= att_deg && p <= att_deg, "roll/pitch {r}/{p}° RMS");
    assert_honest(&c, transform);
    c
}

/// The `thesis` filter starting at rest with a raw gyro: the PX4 SITL mission log with
/// +3 °/s on every gyro axis (norm 0.09 rad/s). The rest test wanted a mean rate below
/// 0.05 rad/s in norm, so the start was never at rest, the bias stayed unestimated and
/// the tilt drifted: roll 6.44° RMS, 10 % inside 3σ.
#[test]
fn thesis_starts_at_rest_with_a_raw_gyro_bias() {
    let dir = degraded_support::shared_data().expect("../shared/data");
    let rec = degraded_support::ulog(&dir.join("px4-sitl-mission-events.ulg"), "sitl", None);
    run_transformed(&rec, "thesis", "gyro_bias_dps=3", 1.0);
}

/// A 1 Hz receiver (the default of most NMEA receivers): the solution is `Valid` and not
/// dead reckoning between fixes. "GNSS fused in the last second" was measured from the
/// output time while fixes are fused on the delayed horizon: with one fix a second it was
/// not recent for the horizon's lag in every second, and the car at 1 Hz read `Degraded`
/// with `DEAD_RECKONING` set in 81 of its 401 epochs after 20 s (20 %); now 0.
#[test]
fn a_1_hz_receiver_keeps_the_solution_valid() {
    use common::msg::{NavFlags, SolutionStatus};
    use common::replay::ReplayRecord;
    let rec = sim("car", ScenarioKind::Car, SensorGrade::Thesis, 60.0);
    let recs = degraded_support::transformed(&rec, "gnss_hz=1");
    let mut e = ekf_worker::registry::create("eskf", "car").unwrap();
    let (mut n, mut valid, mut dr) = (0u32, 0u32, 0u32);
    for r in &recs {
        match r {
            ReplayRecord::Imu(x) => drop(e.feed_imu(x)),
            ReplayRecord::Gnss(x) => drop(e.feed_gnss(x)),
            ReplayRecord::Baro(x) => drop(e.feed_baro(x)),
            ReplayRecord::Mag(x) => drop(e.feed_mag(x)),
            ReplayRecord::Truth(tr) if tr.t_us >= 20_000_000 => {
                let s = e.state();
                n += 1;
                valid += u32::from(s.status == SolutionStatus::Valid);
                dr += u32::from(s.flags.has(NavFlags::DEAD_RECKONING));
            }
            _ => {}
        }
    }
    println!("Valid {valid}, dead reckoning {dr} of {n} epochs");
    assert!(n > 300, "{n} epochs");
    let f = f64::from(valid) / f64::from(n);
    assert!(f >= 0.95, "Valid in {:.0} % of the epochs", f * 100.0);
    assert_eq!(dr, 0, "dead reckoning in {dr} of {n} epochs");
}

/// An uncalibrated consumer magnetometer (the consumer circuit, 120 s) with
/// `mag_tilt = false`: its field corrects heading, Earth field and bias but not roll and
/// pitch, whose information in it (the inclination) the soft iron corrupts. With the
/// default the roll is 3.16° RMS and 81 % inside 3σ (the matrix's failing cells), 2.19°
/// and 81 % (yaw) at 1 Hz GNSS, 2.72° and 92 % at a 10 Hz IMU; with it off 2.54°, 99 %;
/// 2.39°, 99 %; 2.27°, 99 % (EQUATIONS.md §5).
#[test]
fn consumer_magnetometer_without_tilt_correction_keeps_an_honest_attitude() {
    use ekf_worker::estimator::ParamValue;
    let rec = sim(
        "circuit consumer",
        ScenarioKind::Circuit,
        SensorGrade::Consumer,
        120.0,
    );
    for transform in ["intact", "gnss_hz=1", "imu_hz=10"] {
        let recs = degraded_support::transformed(&rec, transform);
        let mut est = ekf_worker::registry::create("eskf", "consumer").unwrap();
        est.set_param("mag_tilt", ParamValue::Bool(false)).unwrap();
        let c = degraded_support::run_estimator(est, &recs);
        println!(
            "{}",
            row(&rec.name, "eskf mag_tilt=false", transform, &c, &[])
        );
        let (r, p) = (c.roll_rms_deg.unwrap(), c.pitch_rms_deg.unwrap());
        assert!(r <= 3.0 && p <= 3.0, "{transform}: roll/pitch {r}/{p}° RMS");
        assert_honest(&c, transform);
        assert!(c.heading_rms_deg.unwrap() <= 3.0);
    }
}

/// An uncalibrated consumer magnetometer (45 µT of hard iron: the field reads 73 % off the
/// World Magnetic Model's at the first fix) on the circuit. Fused from the start, its
/// heading — not separable from its bias at rest — was vouched for 13° off at σ 5°, and the
/// take-off acceleration read that heading error as roll: 3.30° RMS, 78 % of the roll
/// epochs inside 3σ. Beyond `mag_wait_dev_ut` it waits for the GNSS heading (not vouched
/// for at rest meanwhile), then restarts from the model's field with the bias
/// `m − Rᵀ m_n` and is fused for the rest of the run.
#[test]
fn uncalibrated_magnetometer_waits_for_the_gnss_heading() {
    use common::msg::NavFlags;
    use common::replay::ReplayRecord;
    use ekf_worker::estimator::{Estimator, ParamValue};
    let rec = sim(
        "circuit consumer",
        ScenarioKind::Circuit,
        SensorGrade::Consumer,
        120.0,
    );
    let mut e = ekf_worker::eskf::new("wait");
    let mut at_rest = None;
    for r in &rec.records {
        degraded_support::feed(&mut e, r);
        if let ReplayRecord::Truth(t) = r {
            if t.t_us >= 20_000_000 && at_rest.is_none() {
                at_rest = Some(e.state().flags);
            }
        }
    }
    let c = *e.counters();
    assert_eq!(c.mag_strength_fails, 1, "{c:?}");
    assert!(c.mag_awaiting_heading > 500, "{c:?}");
    assert_eq!(c.mag_bias_resets, 1, "{c:?}");
    assert!(c.mag_3d > 5000, "fused again after the heading: {c:?}");
    let f = at_rest.expect("20 s");
    assert!(
        f.has(NavFlags::ATTITUDE_VALID) && !f.has(NavFlags::HEADING_VALID),
        "at rest: level, heading not vouched for: {f:?}"
    );
    for (wait_ut, honest) in [(20.0, true), (0.0, false)] {
        let mut est = ekf_worker::registry::create("eskf", "wait").unwrap();
        est.set_param("mag_wait_dev_ut", ParamValue::F64(wait_ut))
            .unwrap();
        let cell = degraded_support::run_estimator(est, &rec.records);
        println!(
            "{}",
            row(
                &rec.name,
                &format!("eskf mag_wait_dev_ut={wait_ut}"),
                "intact",
                &cell,
                &[]
            )
        );
        let (inside, what) = cell.honesty.unwrap();
        assert_eq!(
            inside >= 0.9,
            honest,
            "{what} {:.0} % inside 3σ",
            inside * 100.0
        );
        if honest {
            assert!(cell.roll_rms_deg.unwrap() <= 2.5, "{cell:?}");
            assert!(cell.heading_rms_deg.unwrap() <= 3.0, "{cell:?}");
        }
    }
}

/// A vehicle pulling away gently while its heading is still unknown (GNSS holds position
/// and velocity, the zero-velocity update keeps the tilt on the ground): the IMU still
/// looked still at 0.5–2 m/s, so zero velocity was fused against a receiver reporting the
/// motion — the circuit's tilt turned by 4° and its accelerometer bias by 0.8 m/s² in
/// 1.5 s (60 s with the 50 Hz IMU: roll 1.65° RMS; 1.00° since). The thesis unit's
/// magnetometer (11 µT off the model) is set aside here with `mag_wait_dev_ut` = 5 µT, so
/// its heading waits for motion.
#[test]
fn no_zero_velocity_against_a_receiver_reporting_motion() {
    use ekf_worker::estimator::ParamValue;
    let rec = sim("circuit", ScenarioKind::Circuit, SensorGrade::Thesis, 60.0);
    let recs = degraded_support::transformed(&rec, "imu_hz=50");
    let mut est = ekf_worker::registry::create("eskf", "pull-away").unwrap();
    est.set_param("mag_wait_dev_ut", ParamValue::F64(5.0))
        .unwrap();
    let c = degraded_support::run_estimator(est, &recs);
    println!(
        "{}",
        row(&rec.name, "eskf mag_wait_dev_ut=5", "imu_hz=50", &c, &[])
    );
    let r = c.roll_rms_deg.unwrap();
    assert!(r <= 1.3, "roll {r}° RMS");
    assert_honest(&c, "pull-away");
}

/// The thesis model has no accelerometer-bias state: the consumer unit's raw 0.35/−0.5
/// m/s² hold its tilt 3.6° off (b/g), which its covariance cannot know. The reported
/// roll/pitch σ add that tilt (I-22, from the error the rest start measures, 0.7 m/s²):
/// before, 47 % of the epochs flagged valid lay inside 3σ (roll).
#[test]
fn thesis_tilt_sigma_holds_an_uncalibrated_accelerometers_bias() {
    let rec = sim(
        "sim circuit consumer",
        ScenarioKind::Circuit,
        SensorGrade::Consumer,
        90.0,
    );
    let c = run("thesis", &rec.records);
    assert!(c.roll_rms_deg.is_some_and(|r| r > 2.0), "{c:?}");
    assert_honest(&c, "thesis consumer circuit");
}

/// A receiver without `vd`: the thesis filter aligns its heading to the course with the
/// receiver's horizontal velocity, not its own. Its own had been turned by the unknown
/// heading during the take-off run, and re-resolving it with the course left a sideways
/// body velocity that the next updates read as a 12.6° heading error at σ 1.7° (12 % of
/// the valid headings inside 3σ over the circuit's first 40 s).
#[test]
fn thesis_aligns_the_heading_without_a_vertical_velocity() {
    let rec = sim(
        "sim circuit",
        ScenarioKind::Circuit,
        SensorGrade::Thesis,
        40.0,
    );
    run_transformed(&rec, "thesis", "strip=vd", 2.0);
}

/// A receiver without `vd` (the fixed-wing's telemetry): the thesis filter still starts
/// at rest from its horizontal velocity and takes the gyro bias from the mean rate. The
/// rest test wanted the full NED velocity, so such a start was never at rest (and began
/// at zero velocity in motion): with +3 °/s on every gyro axis roll/pitch 2.86/4.41° RMS.
#[test]
fn thesis_starts_at_rest_without_a_vertical_velocity() {
    let rec = sim(
        "sim fixed-wing",
        ScenarioKind::FixedWing,
        SensorGrade::Thesis,
        120.0,
    );
    run_transformed(&rec, "thesis", "gyro_bias_dps=3", 2.0);
}

/// The `eskf` on the PX4 SITL mission log, the vehicle standing on the ground, its fixes
/// cut to 1 Hz. With GNSS aiding, a rest the IMU tells and the receiver confirms fuses
/// zero velocity (as EKF2 does while its land detector says "at rest"). Before, the
/// velocity drifted by 0.2 m/s between the fixes and the position by 0.27 m (0.15 m RMS
/// against PX4's estimate; the receiver reports 0.3 m and 0.25 m/s).
#[test]
fn eskf_holds_a_standing_vehicle_between_slow_fixes() {
    let dir = degraded_support::shared_data().expect("../shared/data");
    let rec = degraded_support::ulog(
        &dir.join("px4-sitl-mission-events.ulg"),
        "sitl-mission",
        None,
    );
    let recs = degraded_support::transformed(&rec, "gnss_hz=1");
    let c = degraded_support::run("eskf", &recs);
    println!("{}", row(&rec.name, "eskf", "gnss_hz=1", &c, &[]));
    let h = c.h_rms_m.expect("position valid");
    assert!(h < 0.1, "horizontal {h:.3} m RMS");
    assert_honest(&c, "gnss_hz=1");
}

/// The `eskf` without a magnetometer on vehicles that stand (the PX4 SITL mission log on
/// the ground) or barely turn (the 2016 flight controller's log, no receiver): the
/// heading is unknown, so a zero-innovation heading update holds the yaw variance (as
/// EKF2 does) and, at a receiver-confirmed rest, the zero-velocity update keeps the
/// velocity (no reset to each fix), and the heading is reported unknown. Before, the
/// zero-velocity updates turned the unknown yaw by 50° in 10 s and the tilt with it, and
/// each fix's velocity reset cut the correlation that levels the filter: SITL roll 1.11°
/// RMS (drifting 0.06 °/s), the 2016 log 0.45°.
#[test]
fn eskf_levels_without_a_magnetometer_while_the_heading_is_unknown() {
    let dir = degraded_support::shared_data().expect("../shared/data");
    for (f, lim) in [
        ("px4-sitl-mission-events.ulg", 0.6),
        ("px4-auav-x21-2016.ulg", 0.3),
    ] {
        let rec = degraded_support::ulog(&dir.join(f), f, None);
        let recs = degraded_support::transformed(&rec, "drop=mag");
        let c = degraded_support::run("eskf", &recs);
        println!("{}", row(f, "eskf", "drop=mag", &c, &[]));
        let (r, p) = (c.roll_rms_deg.unwrap(), c.pitch_rms_deg.unwrap());
        assert!(r <= lim && p <= lim, "{f}: roll/pitch {r:.2}/{p:.2}° RMS");
        assert_honest(&c, f);
        // Nothing observes the heading on these logs: it is reported unknown (σ of a
        // heading uniform on the circle, π/√3), not the 17–30° the filter's bounded
        // yaw variance would say.
        let mut e = ekf_worker::registry::create("eskf", "test").unwrap();
        let mut n = 0;
        for r in &recs {
            degraded_support::feed(e.as_mut(), r);
            if !matches!(r, common::replay::ReplayRecord::Imu(_)) {
                continue;
            }
            let s = e.state();
            if s.status == common::msg::SolutionStatus::Invalid {
                continue;
            }
            assert!(!s.flags.has(common::msg::NavFlags::HEADING_VALID), "{f}");
            let sd = s.sigma.att_rad[2];
            assert!(
                (sd - std::f64::consts::PI / 3f64.sqrt()).abs() < 1e-9,
                "{f}: heading σ {:.1}° while unknown",
                sd.to_degrees()
            );
            n += 1;
        }
        assert!(n > 1000, "{f}: {n} epochs");
    }
}
