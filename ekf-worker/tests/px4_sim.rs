//! The `px4` variant (PX4 EKF2) on the project's simulator: the first minutes of the
//! `circuit` with the thesis unit's sensors (ground roll, climb, turns at 30° bank).
//!
//! As in `eskf_sim.rs`, the run's true calibration is applied to the IMU and
//! magnetometer samples (what the unit's sensor board does before the estimator sees
//! them), and the magnetic declination is the one of the simulator's field at the site
//! (as a world-model lookup would give), passed to EKF2 instead of its own WMM. (After
//! its in-flight magnetometer alignment EKF2 takes the Earth field from the WMM anyway,
//! which is also the simulator's default field — see `src/px4.rs`.)
#![cfg(feature = "px4")]

#[path = "degraded_support/mod.rs"]
mod degraded_support;
mod eskf_support;

use common::msg::{GnssFix, ImuData, ImuSample, NavFlags, NavState, SolutionStatus, Validate};
use common::replay::ReplayRecord;
use ekf_worker::estimator::{Estimator, InputError, ParamValue};
use ekf_worker::px4::{Px4Counters, Px4Ekf};
use eskf_support::sim::{wrap_deg, Cal};
use sensor_publisher::sim::{self, Fault, ScenarioConfig, SimEvent, TruthSample};

/// Horizontal and vertical position error (m) of a state against the truth.
fn pos_error(s: &NavState, tr: &TruthSample) -> (f64, f64) {
    let lat = tr.lat_deg.to_radians();
    let e_n = (s.lat_deg - tr.lat_deg).to_radians() * (common::geo::meridian_radius(lat) + tr.h_m);
    let e_e = (s.lon_deg - tr.lon_deg).to_radians()
        * (common::geo::prime_vertical_radius(lat) + tr.h_m)
        * lat.cos();
    (e_n.hypot(e_e), s.height_m - tr.h_m)
}

/// Error statistics over the epochs the filter flags valid.
#[derive(Debug, Default)]
struct Stats {
    n: usize,
    roll2: f64,
    pitch2: f64,
    yaw2: f64,
    pos_h2: f64,
    vel2: f64,
    max_pos_h: f64,
    first_valid_s: Option<f64>,
    gnss: ekf_worker::estimator::GnssReport,
    final_status: Option<SolutionStatus>,
    gnss_rejected_seen: bool,
    /// Largest horizontal error inside a time window (start s, end s).
    window_max_h: f64,
}

impl Stats {
    fn rms(&self, s: f64) -> f64 {
        (s / self.n.max(1) as f64).sqrt()
    }
    fn report(&self) -> String {
        format!(
            "{} epochs from {:?} s: roll {:.3}° pitch {:.3}° yaw {:.3}° pos_h {:.2} m (max {:.2}) \
             vel {:.3} m/s; final {:?}; window max {:.2} m; gnss rejected seen {}",
            self.n,
            self.first_valid_s,
            self.rms(self.roll2),
            self.rms(self.pitch2),
            self.rms(self.yaw2),
            self.rms(self.pos_h2),
            self.max_pos_h,
            self.rms(self.vel2),
            self.final_status,
            self.window_max_h,
            self.gnss_rejected_seen
        )
    }
}

fn filter_for(cal: &Cal) -> Px4Ekf {
    let mut f = Px4Ekf::new("px4-sim");
    f.set_param("mag_decl_wmm", ParamValue::Bool(false))
        .unwrap();
    f.set_param("mag_declination_deg", ParamValue::F64(cal.decl_deg))
        .unwrap();
    f
}

/// Run the filter over a scenario; score from `from_s` on; `window` is where the
/// largest horizontal error is recorded separately (e.g. around a GNSS fault).
fn run(cfg: ScenarioConfig, from_s: f64, window: (f64, f64)) -> Stats {
    run_with(cfg, from_s, window, |_| {}).0
}

/// [`run`] with every GNSS fix passed through `fix_map` first.
fn run_with(
    cfg: ScenarioConfig,
    from_s: f64,
    window: (f64, f64),
    fix_map: impl Fn(&mut GnssFix),
) -> (Stats, Px4Counters) {
    run_mapped(cfg, from_s, window, fix_map, |x| Some(*x))
}

/// [`run_with`], every IMU sample passed through `imu_map` (`None`: not fed).
fn run_mapped(
    cfg: ScenarioConfig,
    from_s: f64,
    window: (f64, f64),
    fix_map: impl Fn(&mut GnssFix),
    mut imu_map: impl FnMut(&ImuSample) -> Option<ImuSample>,
) -> (Stats, Px4Counters) {
    let s = sim::Simulation::new(cfg).unwrap();
    let cal = Cal::of(&s);
    let mut f = filter_for(&cal);
    let mut st = Stats::default();
    for mut ev in s {
        cal.apply(&mut ev);
        match &ev {
            SimEvent::Imu(x) => {
                if let Some(x) = imu_map(x) {
                    f.feed_imu(&x).unwrap()
                }
            }
            SimEvent::Mag(x) => f.feed_mag(x).unwrap(),
            SimEvent::Baro(x) => f.feed_baro(x).unwrap(),
            SimEvent::Gnss { fix, .. } => {
                let mut fix = *fix;
                fix_map(&mut fix);
                f.feed_gnss(&fix).unwrap()
            }
            SimEvent::Truth(tr) => {
                let t = tr.t_us as f64 * 1e-6;
                let s = f.state();
                assert!(s.validate().is_ok(), "invalid state at {t} s: {s:?}");
                if std::env::var("PX4_SIM_TRACE").is_ok() && tr.t_us % 5_000_000 == 0 {
                    eprintln!(
                        "t {t:5.0} {:?} roll {:7.2} ({:7.2}) pitch {:6.2} ({:6.2}) yaw err {:6.2} sd {:.2}/{:.2}/{:.2}° flags {:b} cs {:x} ba {:?}",
                        s.status,
                        s.roll_deg,
                        tr.roll_deg,
                        s.pitch_deg,
                        tr.pitch_deg,
                        wrap_deg(s.yaw_deg - tr.yaw_deg),
                        s.sigma.att_rad[0].to_degrees(),
                        s.sigma.att_rad[1].to_degrees(),
                        s.sigma.att_rad[2].to_degrees(),
                        s.flags.0,
                        f.control_status_bits(),
                        s.accel_bias_mps2
                    );
                }
                if s.flags.has(NavFlags::GNSS_REJECTED) {
                    st.gnss_rejected_seen = true;
                }
                if s.status != SolutionStatus::Valid {
                    continue;
                }
                st.first_valid_s.get_or_insert(t);
                if t < from_s {
                    continue;
                }
                let (eh, _) = pos_error(&s, tr);
                if t >= window.0 && t <= window.1 {
                    st.window_max_h = st.window_max_h.max(eh);
                }
                let er = wrap_deg(s.roll_deg - tr.roll_deg);
                let ep = wrap_deg(s.pitch_deg - tr.pitch_deg);
                let ey = wrap_deg(s.yaw_deg - tr.yaw_deg);
                st.roll2 += er * er;
                st.pitch2 += ep * ep;
                st.yaw2 += ey * ey;
                st.pos_h2 += eh * eh;
                st.max_pos_h = st.max_pos_h.max(eh);
                st.vel2 += (0..3)
                    .map(|i| (s.vel_ned_mps[i] - tr.vel_ned_mps[i]).powi(2))
                    .sum::<f64>();
                st.n += 1;
            }
            SimEvent::Raw(_) => {}
        }
    }
    st.final_status = Some(f.state().status);
    st.gnss = f.gnss_report();
    (st, *f.counters())
}

fn circuit(seed: u64, duration_s: f64) -> ScenarioConfig {
    sim::scenario("circuit", seed)
        .unwrap()
        .with_duration(duration_s)
        .with_truth_rate(10.0)
}

/// Valid within the first minute and still valid at the end.
fn assert_valid_within_60_s(st: &Stats) {
    assert!(
        st.first_valid_s.is_some_and(|t| t < 60.0),
        "{}",
        st.report()
    );
    assert_eq!(
        st.final_status,
        Some(SolutionStatus::Valid),
        "{}",
        st.report()
    );
}

#[test]
fn px4_aligns_and_tracks_the_simulated_circuit() {
    // 200 s: 20 s at rest, ground roll, climb to 250 m and the first turns.
    let st = run(circuit(1, 200.0), 60.0, (0.0, 0.0));
    eprintln!("px4 circuit seed 1: {}", st.report());
    assert_valid_within_60_s(&st);
    assert!(st.n > 1000, "{}", st.report());
    // Generous bounds (measured: roll 0.05°, pitch 0.27°, yaw 0.29°, 1.8 m, 0.08 m/s):
    // EKF2 with PX4's default tuning on the thesis unit's sensors.
    assert!(
        st.rms(st.roll2) < 1.0 && st.rms(st.pitch2) < 1.0,
        "{}",
        st.report()
    );
    assert!(st.rms(st.yaw2) < 2.0, "{}", st.report());
    assert!(st.rms(st.pos_h2) < 5.0, "{}", st.report());
    assert!(st.rms(st.vel2) < 0.5, "{}", st.report());
}

#[test]
fn px4_tracks_with_every_empty_gnss_field_of_the_replay_spec() {
    // A receiver that reports no accuracies, no satellite count and no vertical velocity
    // (NMEA-only receivers, MAVLink/ROS bridges): EKF2 gets the documented defaults and,
    // for the vertical velocity, its own estimate — never a fabricated 0 m/s, never a
    // dropped fix.
    let (st, c) = run_with(circuit(1, 200.0), 60.0, (0.0, 0.0), |f| {
        f.hacc_m = None;
        f.vacc_m = None;
        f.sacc_mps = None;
        f.vel_d_mps = None;
        f.num_sv = 0;
    });
    eprintln!("px4 circuit seed 1, empty fields: {} ({c:?})", st.report());
    // The report says what was assumed, and that the fixes were fused.
    let r = &st.gnss;
    assert!(r.used > 500 && r.used <= r.fed, "{r:?}");
    assert_eq!(
        (r.hacc_unknown, r.vd_unknown, r.nsv_unknown),
        (r.fed, r.fed, r.fed),
        "{r:?}"
    );
    assert!(
        r.hacc_assumed_m.is_some() && r.sacc_assumed_mps.is_some(),
        "{r:?}"
    );
    assert!(
        r.vd_unknown > 500 && r.nsv_unknown == r.vd_unknown && c.gnss_no_velocity == 0,
        "{r:?} {c:?}"
    );
    assert_valid_within_60_s(&st);
    // The climb to 250 m is in this window: a 0 m/s vertical velocity would show here.
    assert!(st.rms(st.pos_h2) < 5.0, "{}", st.report());
    assert!(st.rms(st.vel2) < 0.8, "{}", st.report());
}

#[test]
fn px4_rejects_a_300_m_gnss_jump() {
    let cfg = circuit(3, 200.0).with_fault(Fault::GnssJump {
        start_s: 150.0,
        duration_s: 5.0,
        offset_ned_m: [300.0, 0.0, 0.0],
    });
    let st = run(cfg, 60.0, (150.0, 170.0));
    eprintln!("px4 circuit seed 3, 300 m jump at 150 s: {}", st.report());
    assert!(st.gnss_rejected_seen, "{}", st.report());
    // The jumped fixes must not pull the solution (300 m if they did).
    assert!(st.window_max_h < 25.0, "{}", st.report());
    assert_eq!(
        st.final_status,
        Some(SolutionStatus::Valid),
        "{}",
        st.report()
    );
}

#[test]
fn px4_rejects_and_counts_bad_input() {
    let s = sim::Simulation::new(circuit(2, 80.0)).unwrap();
    let cal = Cal::of(&s);
    let mut f = filter_for(&cal);
    let mut last_imu = None;
    let mut last_gnss = None;
    let mut expected_rejections = 0u32;
    for mut ev in s {
        cal.apply(&mut ev);
        match &ev {
            SimEvent::Imu(x) => {
                f.feed_imu(x).unwrap();
                last_imu = Some(*x);
            }
            SimEvent::Mag(x) => f.feed_mag(x).unwrap(),
            SimEvent::Baro(x) => f.feed_baro(x).unwrap(),
            SimEvent::Gnss { fix, .. } => {
                f.feed_gnss(fix).unwrap();
                last_gnss = Some(*fix);
            }
            _ => {}
        }
    }
    let before = f.state();
    assert_eq!(before.status, SolutionStatus::Valid, "{before:?}");
    assert_eq!(before.rejected_inputs, 0);
    let imu = last_imu.unwrap();
    let fix = last_gnss.unwrap();

    // NaN and absurd IMU values.
    let mut bad = imu;
    bad.t_us += 5000;
    bad.data = ImuData::Rate {
        gyro_rad_s: [f64::NAN, 0.0, 0.0],
        accel_mps2: [0.0, 0.0, -9.8],
    };
    assert!(matches!(f.feed_imu(&bad), Err(InputError::Invalid(_))));
    bad.data = ImuData::Rate {
        gyro_rad_s: [0.0; 3],
        accel_mps2: [1e7, 0.0, -9.8],
    };
    assert!(matches!(f.feed_imu(&bad), Err(InputError::Invalid(_))));
    // Time going backwards and a duplicate.
    let mut back = imu;
    back.t_us -= 3000;
    assert!(matches!(
        f.feed_imu(&back),
        Err(InputError::TimeBackwards { .. })
    ));
    assert!(matches!(f.feed_imu(&imu), Err(InputError::Duplicate(_))));
    expected_rejections += 4;
    // GNSS: NaN latitude, infinite velocity, a fix older than the last one.
    let mut g = fix;
    g.t_us += 200_000;
    g.lat_deg = f64::NAN;
    assert!(matches!(f.feed_gnss(&g), Err(InputError::Invalid(_))));
    g.lat_deg = fix.lat_deg;
    g.vel_n_mps = Some(f64::INFINITY);
    assert!(matches!(f.feed_gnss(&g), Err(InputError::Invalid(_))));
    let mut old = fix;
    old.t_us -= 200_000;
    assert!(matches!(
        f.feed_gnss(&old),
        Err(InputError::TimeBackwards { .. })
    ));
    expected_rejections += 3;
    // Barometer and magnetometer.
    let baro = common::msg::BaroSample {
        t_us: imu.t_us,
        pressure_pa: f64::NEG_INFINITY,
        temp_c: None,
    };
    assert!(matches!(f.feed_baro(&baro), Err(InputError::Invalid(_))));
    let mag = common::msg::MagSample {
        t_us: imu.t_us,
        field_ut: [f64::NAN, 20.0, 40.0],
    };
    assert!(matches!(f.feed_mag(&mag), Err(InputError::Invalid(_))));
    expected_rejections += 2;

    let after = f.state();
    assert_eq!(after.rejected_inputs, expected_rejections);
    assert!(after.flags.has(NavFlags::BAD_INPUT));
    assert!(after.validate().is_ok());
    // Nothing was propagated: the solution is unchanged and still valid.
    assert_eq!(after.status, SolutionStatus::Valid);
    assert_eq!(after.resets.reinit, 0);
    assert_eq!(after.quat_nb, before.quat_nb);
    assert_eq!(after.lat_deg, before.lat_deg);

    // A long IMU gap re-initialises with a flag; the filter then starts again.
    let mut late = imu;
    late.t_us += 3_000_000;
    f.feed_imu(&late).unwrap();
    let s = f.state();
    assert_eq!(s.resets.reinit, 1);
    assert!(s.flags.has(NavFlags::REINITIALISED));
    assert!(s.status < SolutionStatus::Degraded);
    assert!(s.validate().is_ok());
}

#[test]
fn px4_fuses_gnss_within_5_s_and_runs_on_a_10_hz_imu() {
    // An autopilot's telemetry-rate IMU (10 Hz rates): EKF2 clamps an IMU interval to
    // twice its 10 ms prediction period, so the variant feeds each 100 ms increment in
    // ten parts; before that it never fused a fix. And EKF2's own 10 s GPS health time
    // is 2 s here: position within 5 s of the first usable fix, as for the other variants.
    // The thesis unit's 200 Hz rates integrated to 100 ms increments, as an autopilot's
    // integrated IMU stream sends them.
    let mut acc: Option<(u64, f64, [f64; 3], [f64; 3])> = None;
    let mut last_t: Option<u64> = None;
    let to_10_hz = |x: &ImuSample| -> Option<ImuSample> {
        let (w, a) = x.rate_and_force();
        let dt = last_t.map_or(0.005, |l| (x.t_us - l) as f64 * 1e-6);
        last_t = Some(x.t_us);
        let (t0, sdt, th, v) = acc.get_or_insert((x.t_us, 0.0, [0.0; 3], [0.0; 3]));
        *sdt += dt;
        for i in 0..3 {
            th[i] += w[i] * dt;
            v[i] += a[i] * dt;
        }
        if x.t_us - *t0 < 95_000 {
            return None;
        }
        let out = ImuSample {
            t_us: x.t_us,
            data: ImuData::Delta {
                dt_s: *sdt,
                dtheta_rad: *th,
                dvel_mps: *v,
            },
            temp_c: x.temp_c,
            clip: x.clip,
        };
        acc = None;
        Some(out)
    };
    let (st, c) = run_mapped(circuit(1, 120.0), 40.0, (0.0, 0.0), |_| {}, to_10_hz);
    eprintln!("px4 circuit seed 1, IMU 10 Hz: {} ({c:?})", st.report());
    let r = &st.gnss;
    assert!(r.used > 300, "{r:?}");
    assert!(
        r.first_use_after_s.is_some_and(|t| t <= 5.0),
        "first fix fused {:?} s after the first usable one",
        r.first_use_after_s
    );
    assert_valid_within_60_s(&st);
    assert!(st.n > 500, "{}", st.report());
    // Measured: roll/pitch 0.4/0.6°, 1.2 m.
    assert!(
        st.rms(st.roll2) < 2.0 && st.rms(st.pitch2) < 2.0,
        "{}",
        st.report()
    );
    assert!(st.rms(st.pos_h2) < 5.0, "{}", st.report());
}

/// A real flight controller's log (`ground-station/tests/data`, PX4 fmu-v5 sample): EKF2,
/// barely moving, resets its yaw to its yaw estimator bank 71° off with σ 14.7° and calls
/// the yaw aligned. The variant vouches for a heading only with σ < 10° (as the other
/// variants do), so every heading it flags valid lies inside 3σ of the log's own estimate
/// (0 % before the bound).
#[test]
fn px4_vouches_for_a_heading_only_within_10_deg_sigma() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../ground-station/tests/data/px4-fmu-v5-sample-small.ulg");
    let rec = degraded_support::ulog(&path, "fmu-v5", None);
    let mut est = Px4Ekf::new("t");
    let mut valid_epochs = 0;
    for r in &rec.records {
        degraded_support::feed(&mut est, r);
        if matches!(r, ReplayRecord::Imu(_)) {
            let st = est.state();
            if st.flags.has(NavFlags::HEADING_VALID) {
                assert!(
                    st.sigma.att_rad[2] < 10f64.to_radians(),
                    "heading flagged valid with σ {:.1}° at {} µs",
                    st.sigma.att_rad[2].to_degrees(),
                    st.t_us
                );
            }
            if st.flags.has(NavFlags::ATTITUDE_VALID) {
                valid_epochs += 1;
                assert!(st.sigma.att_rad[0].max(st.sigma.att_rad[1]) < 5f64.to_radians());
            }
        }
    }
    assert!(valid_epochs > 0, "attitude never valid");
    degraded_support::assert_honest(&degraded_support::run("px4", &rec.records), "fmu-v5");
}

/// The receiver's slowly varying error (the simulator's, ~1.2 m horizontal) is not white:
/// EKF2's position variance averages it away, and its own east σ held 64 % of the errors
/// inside 3σ on the simulated circuit. The reported σ keeps the receiver's error
/// (`gnss_corr_sd_ne`, `hacc`/√2 when reported), so ≥ 90 % lie inside 3σ per axis.
#[test]
fn px4_position_sigma_keeps_the_receivers_slowly_varying_error() {
    let rec = degraded_support::simulated(
        "sim circuit",
        sim::ScenarioKind::Circuit,
        sim::SensorGrade::Thesis,
        7,
        120.0,
    );
    let mut est = Px4Ekf::new("t");
    let (mut n, mut inside) = (0usize, [0usize; 2]);
    for r in &rec.records {
        degraded_support::feed(&mut est, r);
        let ReplayRecord::Truth(t) = r else {
            continue;
        };
        let s = est.state();
        let (Some(lat), Some(lon)) = (t.lat_deg, t.lon_deg) else {
            continue;
        };
        if !s.flags.has(NavFlags::POSITION_VALID) {
            continue;
        }
        let la = lat.to_radians();
        let e_n = (s.lat_deg - lat).to_radians() * common::geo::meridian_radius(la);
        let e_e =
            (s.lon_deg - lon).to_radians() * common::geo::prime_vertical_radius(la) * la.cos();
        n += 1;
        for (i, e) in [e_n, e_e].into_iter().enumerate() {
            if e.abs() <= 3.0 * s.sigma.pos_ned_m[i] {
                inside[i] += 1;
            }
        }
    }
    assert!(n > 500, "{n} epochs with the position valid");
    for (i, axis) in ["north", "east"].into_iter().enumerate() {
        let f = inside[i] as f64 / n as f64;
        assert!(
            f >= 0.9,
            "{axis}: {:.0} % of {n} epochs inside 3σ",
            f * 100.0
        );
    }
}

/// EKF2 learns a raw gyro's bias at rest only when told the vehicle is at rest (PX4's land
/// detector, `set_vehicle_at_rest`: zero-rate and zero-velocity fusion). The simulated
/// fixed-wing (no magnetometer, 10 s on the ground before the take-off run) has a
/// vertical gyro bias EKF2 cannot see in straight flight: without the rest input its yaw
/// drifted at 0.7 °/s to 37° off in 80 s, flagged valid with σ 4°. Now the variant flags
/// the rest (`STATIONARY`) and the heading stays within a few degrees.
#[test]
fn px4_learns_the_gyro_bias_at_rest_and_holds_the_heading_without_a_magnetometer() {
    let rec = degraded_support::simulated(
        "sim fixed-wing",
        sim::ScenarioKind::FixedWing,
        sim::SensorGrade::Thesis,
        7,
        90.0,
    );
    let mut est = Px4Ekf::new("t");
    let (mut rest_epochs, mut moving_rest) = (0usize, 0usize);
    let (mut n, mut sq, mut worst) = (0usize, 0.0f64, 0.0f64);
    for r in &rec.records {
        degraded_support::feed(&mut est, r);
        let ReplayRecord::Truth(t) = r else {
            continue;
        };
        let s = est.state();
        let speed = t.vn.unwrap_or(0.0).hypot(t.ve.unwrap_or(0.0));
        if s.flags.has(NavFlags::STATIONARY) {
            rest_epochs += 1;
            if speed > 1.0 {
                moving_rest += 1;
            }
        }
        let (Some(yaw), true) = (t.yaw_deg, t.t_us >= 30_000_000) else {
            continue;
        };
        let e = wrap_deg(s.yaw_deg - yaw);
        n += 1;
        sq += e * e;
        worst = worst.max(e.abs());
    }
    assert!(rest_epochs > 20, "at rest at {rest_epochs} epochs");
    assert_eq!(moving_rest, 0, "flagged at rest while moving");
    let rms = (sq / n as f64).sqrt();
    assert!(n > 300, "{n} epochs");
    assert!(
        rms < 2.0 && worst < 5.0,
        "heading RMS {rms:.2}°, worst {worst:.1}°"
    );
}

/// EKF2 models no gyro scale factor or misalignment: on the simulated fixed-wing's raw
/// thesis unit (non-orthogonality to 2 %) its roll and pitch were 2.5° off after a turn
/// at σ 0.3°, 88 % inside 3σ (0.16° and 92 % with the unit's calibration applied). The
/// reported σ adds the errors no state absorbs, as the other variants do (`att_floor_deg`,
/// `imu_scale_sd`), and the same flight is honest; with both at 0 it is not.
#[test]
fn px4_attitude_sigma_keeps_the_unmodelled_gyro_errors() {
    let rec = degraded_support::simulated(
        "sim fixed-wing",
        sim::ScenarioKind::FixedWing,
        sim::SensorGrade::Thesis,
        7,
        120.0,
    );
    let cell = degraded_support::run_estimator(Box::new(Px4Ekf::new("t")), &rec.records);
    degraded_support::assert_honest(&cell, "px4 sim fixed-wing");
    let mut bare = Px4Ekf::new("t");
    bare.set_param("att_floor_deg", ParamValue::F64(0.0))
        .unwrap();
    bare.set_param("imu_scale_sd", ParamValue::F64(0.0))
        .unwrap();
    let cell = degraded_support::run_estimator(Box::new(bare), &rec.records);
    let (inside, what) = cell.honesty.expect("valid epochs");
    assert!(
        inside < 0.9,
        "EKF2's own σ is honest here ({what} {:.0} %): the test no longer tests anything",
        inside * 100.0
    );
}

/// The simulated circuit on the consumer unit (matrix seed 7), `secs` long.
fn consumer_circuit(secs: f64) -> degraded_support::Recording {
    degraded_support::simulated(
        "sim circuit consumer",
        sim::ScenarioKind::Circuit,
        sim::SensorGrade::Consumer,
        7,
        secs,
    )
}

/// The consumer unit's raw gyro (biases 2.9/−3.6/4.0 °/s, beside an idling engine) is
/// taken for rest too: EKF2 then learns its vertical bias (3.8 °/s) before the take-off.
/// Without the rest input it had learned 1.3 °/s with σ 0.06 °/s and its heading drifted
/// to 111° RMS off from 20 s in motion, flagged valid.
#[test]
fn px4_learns_a_consumer_gyros_bias_at_rest() {
    let rec = consumer_circuit(90.0);
    let cell = degraded_support::run("px4", &rec.records);
    let h = cell.heading_rms_deg.expect("heading in motion");
    assert!(h < 6.0, "heading RMS {h:.1}° from 20 s in motion");
}

/// The consumer unit's raw accelerometer (biases 0.35/−0.5/0.45 m/s²) beyond the library's
/// `EKF2_ABL_LIM` of 0.4 m/s², which clamps every axis: EKF2 could not take in the z and y
/// biases, and the simulated circuit (120 s) read pitch 4.10° and heading 5.21° RMS. With
/// the limit at PX4's top of range (0.8): pitch 1.55°, heading 2.88° (roll 2.22 → 3.69°:
/// the y bias, free now, is not held where it is; with `mag_check`, the heading from
/// motion only: pitch 1.77°, heading 1.70°).
#[test]
fn px4_learns_a_consumer_accelerometers_bias_beyond_the_library_limit() {
    let rec = consumer_circuit(120.0);
    let cell = degraded_support::run("px4", &rec.records);
    let p = cell.pitch_rms_deg.expect("pitch");
    assert!(p < 2.5, "pitch RMS {p:.2}°");
    let h = cell.heading_rms_deg.expect("heading in motion");
    assert!(h <= 3.0, "heading RMS {h:.2}° from 20 s in motion");
}

/// The `px4` variant's fitted latency is the whole latency from the stamps; it was added
/// to the user's `gnss_delay_s`: a user's 0.2 s and a fitted 0.19 s made EKF2 wait
/// 0.38 s on the simulated car 0.2 s late (3.6 m against 0.6 m, 57 % inside 3σ).
#[test]
fn px4_fitted_latency_replaces_the_users_not_adds_to_it() {
    let rec = degraded_support::simulated(
        "car",
        sim::ScenarioKind::Car,
        sim::SensorGrade::Thesis,
        7,
        120.0,
    );
    let recs = degraded_support::transformed(&rec, "gnss_delay_s=0.2");
    let mut est = ekf_worker::registry::create("px4", "late").unwrap();
    est.set_param("gnss_delay_s", ParamValue::F64(0.2)).unwrap();
    let c = degraded_support::run_estimator(est, &recs);
    println!(
        "{}",
        degraded_support::row("car, 0.2 s given + fit", "px4", "gnss+0.2s", &c, &[])
    );
    let fit = c.latency_fit_s.expect("latency fitted");
    let used = c.latency_s.unwrap();
    assert!((fit - 0.2).abs() <= 0.03, "latency fit {fit} s");
    assert!((used - 0.2).abs() <= 0.03, "latency used {used} s");
    let h = c.h_rms_m.unwrap();
    assert!(h <= 1.0, "horizontal {h} m");
    degraded_support::assert_honest(&c, "px4, late receiver, latency given and fitted");
}

/// The consumer unit (raw accelerometer biases 0.35/−0.5/0.45 m/s², 45 µT of hard iron)
/// on the simulated circuit, 120 s: EKF2 levelled 3.8° off in roll and held it at σ
/// 1.15° (its accelerometer-bias prior, `EKF2_ABIAS_INIT` 0.2 m/s²; the y bias was never
/// learned), and aligned its heading 19° off from the magnetometer at σ 5.7° for the 28 s
/// before take-off: 23 % of the roll epochs inside 3σ. Now the roll/pitch σ hold the tilt
/// of the accelerometer error a rest shows beyond that prior (0.7 m/s² on |f|: 4°), and
/// EKF2's field-strength check (`mag_check`) refuses the magnetometer, so the heading
/// waits for motion: ≥ 90 % of every quantity inside 3σ, heading 1.7° RMS in motion.
#[test]
fn px4_vouches_only_for_what_an_uncalibrated_unit_gives() {
    let rec = consumer_circuit(120.0);
    let cell = degraded_support::run("px4", &rec.records);
    println!(
        "{}",
        degraded_support::row("consumer circuit", "px4", "intact", &cell, &[])
    );
    degraded_support::assert_honest(&cell, "px4, consumer circuit");
    let h = cell.heading_rms_deg.expect("heading in motion");
    assert!(h <= 3.0, "heading RMS {h:.2}° from 20 s in motion");
}

/// A receiver stamping its fixes 0.2 s after their time of validity (the held-out car's):
/// the variant fits the latency on line (`gnss_delay_auto`, the fit the other variants
/// use, on EKF2's attitude) and gives it to EKF2 as its GNSS delay, whose observation
/// buffers now hold it (`EKF2_DELAY_MAX` was the library's 110 ms). Before: latency
/// unknown, horizontal RMS 4.20 m against the receiver's 2.08 m, 51 % inside 3σ.
#[test]
fn px4_fits_a_late_receivers_latency() {
    let rec = degraded_support::simulated(
        "sim car",
        sim::ScenarioKind::Car,
        sim::SensorGrade::Thesis,
        7,
        120.0,
    );
    let recs = degraded_support::transformed(&rec, "gnss_delay_s=0.2");
    let cell = degraded_support::run("px4", &recs);
    let lat = cell.latency_s.expect("latency reported");
    assert!((0.17..=0.25).contains(&lat), "latency used {lat} s");
    let (h, rx) = (cell.h_rms_m.unwrap(), cell.receiver_h_rms_m.unwrap());
    assert!(h <= rx, "horizontal {h:.2} m, receiver {rx:.2} m");
    degraded_support::assert_honest(&cell, "px4 car, late receiver");
}
