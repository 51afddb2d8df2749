//! Behaviour of the thesis EKF on generated flights and on bad input.

mod thesis_support;

use common::msg::{
    BaroSample, ClipFlags, GnssFix, ImuData, ImuSample, MagSample, NavFlags, SolutionStatus,
    Validate,
};
use ekf_worker::estimator::{Estimator, InputError, ParamValue};
use ekf_worker::thesis::ThesisEkf;
use thesis_support::{run, ErrAcc, Event, Plan};

#[test]
fn converges_on_straight_and_level_with_turns() {
    let plan = Plan::circuit(200.0, 7);
    let flight = plan.fly(100.0, 5.0);
    let mut ekf = ThesisEkf::new("thesis-test");
    let mut acc = ErrAcc::new(60.0);
    let mut statuses = Vec::new();
    run(&mut ekf, &flight, |tr, s| {
        assert!(s.validate().is_ok(), "invalid NavState at {}", tr.t_us);
        acc.add(&flight.ned, tr, s);
        statuses.push((tr.t_us, s.status, s.flags));
    });
    let e = acc.result();
    eprintln!("{e:?}");
    assert!(ekf.heading_aligned());
    assert!(e.roll_rms_deg < 1.0, "roll {e:?}");
    assert!(e.pitch_rms_deg < 1.0, "pitch {e:?}");
    assert!(e.yaw_rms_deg < 3.0, "yaw {e:?}");
    assert!(e.hpos_rms_m < 3.0, "hpos {e:?}");
    assert!(e.vpos_rms_m < 4.0, "vpos {e:?}");
    assert!(e.vel_rms_mps < 0.5, "vel {e:?}");
    let s = ekf.state();
    assert_eq!(s.status, SolutionStatus::Valid);
    assert!(s
        .flags
        .has(NavFlags::GNSS_FUSED | NavFlags::BARO_FUSED | NavFlags::ALIGNED));
    // Before the ground roll reaches 8 m/s the heading is unknown: degraded, heading not
    // valid; afterwards valid with a heading.
    let early: Vec<_> = statuses
        .iter()
        .filter(|(t, st, _)| *t < 10_000_000 && *st != SolutionStatus::Invalid)
        .collect();
    assert!(!early.is_empty());
    assert!(early
        .iter()
        .all(|(_, st, fl)| *st == SolutionStatus::Degraded && !fl.has(NavFlags::HEADING_VALID)));
    assert!(statuses.iter().any(|(t, st, fl)| *t > 30_000_000
        && *st == SolutionStatus::Valid
        && fl.has(NavFlags::HEADING_VALID)));
    // The gyro biases are estimated in the right direction on the vertical axis, which
    // the turns make observable (the thesis itself found bias estimation weak).
    let bz = s.gyro_bias_rad_s[2];
    assert!((bz - plan.gyro_bias[2]).abs() < 1.5e-3, "bz {bz}");
}

#[test]
fn bridges_a_30_s_outage() {
    let mut plan = Plan::circuit(160.0, 11);
    plan.outages.push((100.0, 30.0));
    let flight = plan.fly(100.0, 5.0);
    let mut ekf = ThesisEkf::new("thesis-test");
    let mut at_end = None;
    let mut dr_seen = false;
    let mut acc = ErrAcc::new(60.0);
    run(&mut ekf, &flight, |tr, s| {
        acc.add(&flight.ned, tr, s);
        if tr.t_us >= 110_000_000 && tr.t_us < 130_000_000 {
            dr_seen |= s.flags.has(NavFlags::DEAD_RECKONING);
        }
        if tr.t_us == 129_990_000 {
            at_end = Some(acc.last_hpos);
        }
    });
    assert!(dr_seen);
    let err = at_end.unwrap();
    eprintln!("horizontal error after the 30 s outage: {err:.1} m");
    assert!(err < 150.0, "{err}");
}

fn imu(t_us: u64, g: [f64; 3], a: [f64; 3]) -> ImuSample {
    ImuSample {
        t_us,
        data: ImuData::Rate {
            gyro_rad_s: g,
            accel_mps2: a,
        },
        temp_c: None,
        clip: ClipFlags::default(),
    }
}

fn initialised() -> (ThesisEkf, u64) {
    let flight = Plan::circuit(25.0, 3).fly(100.0, 5.0);
    let mut ekf = ThesisEkf::new("t");
    let mut last = 0;
    for ev in &flight.events {
        match ev {
            Event::Imu(s) => {
                ekf.feed_imu(s).unwrap();
                last = s.t_us;
            }
            Event::Gnss(g) => ekf.feed_gnss(g).unwrap(),
            Event::Baro(b) => ekf.feed_baro(b).unwrap(),
        }
    }
    assert!(ekf.state_vector().is_some());
    (ekf, last)
}

#[test]
fn rejects_non_finite_and_absurd_input() {
    let (mut ekf, t) = initialised();
    let before = ekf.state();
    let bad = [
        imu(t + 10_000, [f64::NAN, 0.0, 0.0], [0.0, 0.0, -9.8]),
        imu(t + 10_000, [0.0, 0.0, 0.0], [f64::INFINITY, 0.0, -9.8]),
        imu(t + 10_000, [0.0, 0.0, 0.0], [0.0, 0.0, -1e7]),
    ];
    for b in &bad {
        assert!(matches!(ekf.feed_imu(b), Err(InputError::Invalid(_))));
    }
    let g = GnssFix {
        t_us: t + 10_000,
        lat_deg: f64::NAN,
        ..Default::default()
    };
    assert!(matches!(ekf.feed_gnss(&g), Err(InputError::Invalid(_))));
    let b = BaroSample {
        t_us: t + 10_000,
        pressure_pa: -5.0,
        temp_c: None,
    };
    assert!(matches!(ekf.feed_baro(&b), Err(InputError::Invalid(_))));
    let m = MagSample {
        t_us: t + 10_000,
        field_ut: [f64::NEG_INFINITY, 0.0, 0.0],
    };
    assert!(matches!(ekf.feed_mag(&m), Err(InputError::Invalid(_))));
    let after = ekf.state();
    assert_eq!(after.rejected_inputs, before.rejected_inputs + 6);
    assert!(after.flags.has(NavFlags::BAD_INPUT));
    assert!(after.validate().is_ok());
    // The solution did not move.
    assert_eq!(after.lat_deg, before.lat_deg);
    assert_eq!(after.roll_deg, before.roll_deg);
}

#[test]
fn time_backwards_and_duplicates_are_rejected() {
    let (mut ekf, t) = initialised();
    let ok = imu(t + 10_000, [0.0; 3], [0.0, 0.0, -9.81]);
    ekf.feed_imu(&ok).unwrap();
    assert_eq!(ekf.feed_imu(&ok), Err(InputError::Duplicate(t + 10_000)));
    let back = imu(t, [0.0; 3], [0.0, 0.0, -9.81]);
    assert!(matches!(
        ekf.feed_imu(&back),
        Err(InputError::TimeBackwards { .. })
    ));
    // A small step back is rejected without losing the solution.
    assert!(ekf.state_vector().is_some());
    assert_eq!(ekf.state().rejected_inputs, 2);
    // A clock restart (far back) re-initialises with the flag set.
    let restart = imu(1000, [0.0; 3], [0.0, 0.0, -9.81]);
    assert!(ekf.feed_imu(&restart).is_err());
    let s = ekf.state();
    assert!(ekf.state_vector().is_none());
    assert_eq!(s.status, SolutionStatus::Invalid);
    assert!(s.flags.has(NavFlags::REINITIALISED));
    assert_eq!(s.resets.reinit, 1);
}

#[test]
fn long_imu_gap_reinitialises() {
    let (mut ekf, t) = initialised();
    assert_ne!(ekf.state().status, SolutionStatus::Invalid);
    ekf.feed_imu(&imu(t + 5_000_000, [0.0; 3], [0.0, 0.0, -9.81]))
        .unwrap();
    let s = ekf.state();
    assert_eq!(s.status, SolutionStatus::Invalid);
    assert!(s.flags.has(NavFlags::REINITIALISED));
    assert_eq!(s.resets.reinit, 1);
    // A short gap (below the limit) is bridged by sub-stepping.
    let (mut ekf, t) = initialised();
    ekf.feed_imu(&imu(t + 300_000, [0.0; 3], [0.0, 0.0, -9.81]))
        .unwrap();
    assert!(ekf.state_vector().is_some());
    assert_eq!(ekf.state().resets.reinit, 0);
}

#[test]
fn output_is_never_nan_under_hostile_but_valid_input() {
    // Wild but in-range input: the filter may diverge, but never emits NaN.
    let (mut ekf, mut t) = initialised();
    for k in 0..2000u64 {
        t += 10_000;
        let s = (k as f64 * 0.37).sin();
        let sample = imu(
            t,
            [40.0 * s, -45.0 * s, 49.0],
            [400.0 * s, -300.0, 450.0 * s],
        );
        let _ = ekf.feed_imu(&sample);
        let st = ekf.state();
        assert!(st.validate().is_ok(), "step {k}: {st:?}");
    }
}

#[test]
fn gating_is_off_by_default_and_rejects_a_jump_when_on() {
    let plan = Plan::circuit(120.0, 5);
    let flight = plan.fly(100.0, 5.0);
    for gating in [false, true] {
        let mut ekf = ThesisEkf::new("t");
        assert_eq!(
            ekf.params()
                .iter()
                .find(|(n, _)| n == "gating")
                .map(|(_, v)| *v),
            Some(ParamValue::Bool(false))
        );
        ekf.set_param("gating", ParamValue::Bool(gating)).unwrap();
        let mut max_err: f64 = 0.0;
        let mut rejected_flag = false;
        let mut ti = 0;
        for ev in &flight.events {
            match ev {
                Event::Imu(s) => {
                    ekf.feed_imu(s).unwrap();
                    while flight.truth[ti].t_us < s.t_us {
                        ti += 1;
                    }
                    let tr = &flight.truth[ti];
                    if tr.t_us > 100_000_000 && tr.t_us < 110_000_000 {
                        let st = ekf.state();
                        rejected_flag |= st.flags.has(NavFlags::GNSS_REJECTED);
                        let p = flight.ned.to_ned(st.lat_deg, st.lon_deg, st.height_m);
                        max_err = max_err.max((p[0] - tr.ned[0]).hypot(p[1] - tr.ned[1]));
                    }
                }
                Event::Gnss(g) => {
                    let mut g = *g;
                    if g.t_us >= 100_000_000 && g.t_us < 105_000_000 {
                        // A 300 m jump north for 5 s.
                        g.lat_deg += 300.0 / 111_200.0;
                    }
                    ekf.feed_gnss(&g).unwrap();
                }
                Event::Baro(b) => ekf.feed_baro(b).unwrap(),
            }
        }
        eprintln!("gating {gating}: max horizontal error during glitch {max_err:.1} m");
        if gating {
            assert!(rejected_flag);
            assert!(max_err < 15.0, "{max_err}");
        } else {
            assert!(!rejected_flag);
            assert!(max_err > 50.0, "{max_err}");
        }
    }
}

#[test]
fn params_round_trip_and_validate() {
    let mut ekf = ThesisEkf::new("t");
    let n = ekf.params().len();
    assert!(n > 20);
    ekf.set_param("r_heading_deg", ParamValue::F64(7.0))
        .unwrap();
    let v = ekf
        .params()
        .into_iter()
        .find(|(k, _)| k == "r_heading_deg")
        .unwrap()
        .1;
    match v {
        ParamValue::F64(x) => assert!((x - 7.0).abs() < 1e-12),
        _ => panic!("type"),
    }
    assert!(ekf
        .set_param("r_heading_deg", ParamValue::F64(f64::NAN))
        .is_err());
    assert!(ekf
        .set_param("r_heading_deg", ParamValue::Bool(true))
        .is_err());
    assert!(ekf.set_param("nonexistent", ParamValue::F64(1.0)).is_err());
    // reset keeps parameters.
    ekf.reset();
    assert!(
        ekf.params().contains(&(
            "r_heading_deg".to_string(),
            ParamValue::F64(7.000000000000001)
        )) || ekf
            .params()
            .contains(&("r_heading_deg".to_string(), ParamValue::F64(7.0)))
    );
}

#[test]
fn frozen_gnss_fix_is_gated_when_gating_is_on() {
    let plan = Plan::circuit(120.0, 9);
    let flight = plan.fly(100.0, 5.0);
    let mut ekf = ThesisEkf::new("t");
    ekf.set_param("gating", ParamValue::Bool(true)).unwrap();
    let mut frozen: Option<GnssFix> = None;
    let mut max_err: f64 = 0.0;
    let mut ti = 0;
    for ev in &flight.events {
        match ev {
            Event::Imu(s) => {
                ekf.feed_imu(s).unwrap();
                while flight.truth[ti].t_us < s.t_us {
                    ti += 1;
                }
                let tr = &flight.truth[ti];
                if tr.t_us > 100_000_000 && tr.t_us < 106_000_000 {
                    let st = ekf.state();
                    let p = flight.ned.to_ned(st.lat_deg, st.lon_deg, st.height_m);
                    max_err = max_err.max((p[0] - tr.ned[0]).hypot(p[1] - tr.ned[1]));
                }
            }
            Event::Gnss(g) => {
                let mut g = *g;
                if g.t_us >= 100_000_000 && g.t_us < 105_000_000 {
                    // The receiver repeats its last fix (position and velocity frozen).
                    let f = *frozen.get_or_insert(g);
                    g = GnssFix { t_us: g.t_us, ..f };
                }
                ekf.feed_gnss(&g).unwrap();
            }
            Event::Baro(b) => ekf.feed_baro(b).unwrap(),
        }
    }
    eprintln!("max horizontal error with a frozen fix: {max_err:.1} m");
    assert!(max_err < 15.0, "{max_err}");
    assert!(ekf.state().flags.0 & NavFlags::REINITIALISED == 0);
}

#[test]
fn reset_returns_to_uninitialised_and_says_so() {
    let (mut ekf, _) = initialised();
    ekf.reset();
    let s = ekf.state();
    assert!(ekf.state_vector().is_none());
    assert_eq!(s.status, SolutionStatus::Invalid);
    assert!(s.flags.has(NavFlags::REINITIALISED));
    assert_eq!(s.resets.reinit, 1);
    assert_eq!(s.variant.as_str(), "thesis");
}

#[test]
fn increment_imu_samples_give_the_same_solution_as_rates() {
    let flight = Plan::circuit(60.0, 13).fly(100.0, 5.0);
    let mut a = ThesisEkf::new("rate");
    let mut b = ThesisEkf::new("delta");
    for ev in &flight.events {
        match ev {
            Event::Imu(s) => {
                a.feed_imu(s).unwrap();
                let (w, f) = s.rate_and_force();
                let dt = 0.01;
                let d = ImuSample {
                    data: ImuData::Delta {
                        dt_s: dt,
                        dtheta_rad: w.map(|x| x * dt),
                        dvel_mps: f.map(|x| x * dt),
                    },
                    ..*s
                };
                b.feed_imu(&d).unwrap();
            }
            Event::Gnss(g) => {
                a.feed_gnss(g).unwrap();
                b.feed_gnss(g).unwrap();
            }
            Event::Baro(p) => {
                a.feed_baro(p).unwrap();
                b.feed_baro(p).unwrap();
            }
        }
    }
    let (xa, xb) = (a.state_vector().unwrap(), b.state_vector().unwrap());
    for i in 0..13 {
        assert!(
            (xa[i] - xb[i]).abs() <= 1e-6 * (1.0 + xa[i].abs()),
            "{i}: {xa:?} {xb:?}"
        );
    }
}

#[test]
fn the_reported_position_sigma_keeps_the_receivers_slowly_varying_error() {
    // I-20 (EQUATIONS-thesis.md): the white-noise R averages the fixes, so P alone falls
    // below the receiver's error; the reported σ adds the receiver's slowly varying part.
    let run_with = |corr_ne: f64, corr_d: f64, hacc: Option<f64>| {
        let flight = Plan::circuit(60.0, 5).fly(100.0, 5.0);
        let mut ekf = ThesisEkf::new("t");
        ekf.set_param("gnss_corr_sd_ne", ParamValue::F64(corr_ne))
            .unwrap();
        ekf.set_param("gnss_corr_sd_d", ParamValue::F64(corr_d))
            .unwrap();
        for ev in &flight.events {
            match ev {
                Event::Imu(s) => ekf.feed_imu(s).unwrap(),
                Event::Gnss(g) => ekf
                    .feed_gnss(&GnssFix {
                        hacc_m: hacc,
                        vacc_m: hacc.map(|h| 2.0 * h),
                        ..*g
                    })
                    .unwrap(),
                Event::Baro(b) => ekf.feed_baro(b).unwrap(),
            }
        }
        ekf.state().sigma.pos_ned_m
    };
    let own = run_with(0.0, 0.0, None);
    let with = run_with(1.4, 2.8, None);
    let reported = run_with(1.4, 2.8, Some(4.0));
    eprintln!("σ NED: filter {own:?}, + model {with:?}, + receiver's 4 m {reported:?}");
    // The filter's own σ after a minute of 5 Hz fixes is below the receiver's 1.4 m.
    assert!(own[0] < 1.4 && own[1] < 1.4, "{own:?}");
    for i in 0..2 {
        let want = (own[i].powi(2) + 1.4f64.powi(2)).sqrt();
        assert!((with[i] - want).abs() < 1e-9, "{with:?} vs {want}");
        // A reported hacc replaces the model: 4 m / √2 per axis.
        assert!(reported[i] >= 4.0 / 2f64.sqrt(), "{reported:?}");
    }
    assert!(
        with[2] >= 2.8 && reported[2] >= 8.0,
        "{with:?} {reported:?}"
    );
}

#[test]
fn the_reported_attitude_sigma_keeps_the_unmodelled_imu_errors() {
    // I-21 (EQUATIONS-thesis.md): an alignment floor and the gyro scale-factor error a
    // turn leaves, added to the reported roll/pitch/yaw σ only.
    let run_with = |floor_deg: f64, scale: f64| {
        let flight = Plan::circuit(120.0, 5).fly(100.0, 5.0);
        let mut ekf = ThesisEkf::new("t");
        ekf.set_param("att_floor_deg", ParamValue::F64(floor_deg))
            .unwrap();
        ekf.set_param("imu_scale_sd", ParamValue::F64(scale))
            .unwrap();
        let mut out = Vec::new();
        for ev in &flight.events {
            match ev {
                Event::Imu(s) => {
                    ekf.feed_imu(s).unwrap();
                    if s.t_us % 1_000_000 == 0 && ekf.heading_aligned() {
                        out.push(ekf.state().sigma.att_rad);
                    }
                }
                Event::Gnss(g) => ekf.feed_gnss(g).unwrap(),
                Event::Baro(b) => ekf.feed_baro(b).unwrap(),
            }
        }
        out
    };
    let own = run_with(0.0, 0.0);
    let floor = run_with(0.2, 0.0);
    let both = run_with(0.2, 0.01);
    assert!(!own.is_empty() && own.len() == both.len());
    let floor_rad = 0.2f64.to_radians();
    let mut turn_extra: f64 = 0.0;
    for ((o, f), b) in own.iter().zip(&floor).zip(&both) {
        for i in 0..3 {
            // The filter is unchanged: the floor adds in quadrature, exactly.
            let want = (o[i].powi(2) + floor_rad.powi(2)).sqrt();
            assert!((f[i] - want).abs() < 1e-12, "{f:?} vs {o:?}");
            assert!(b[i] >= f[i] - 1e-15, "{b:?} < {f:?}");
            turn_extra = turn_extra.max((b[i].powi(2) - f[i].powi(2)).max(0.0).sqrt());
        }
    }
    // The circuit's turns leave a scale-factor term of a few tenths of a degree.
    eprintln!("largest turn term: {:.3}°", turn_extra.to_degrees());
    assert!(turn_extra.to_degrees() > 0.05, "{turn_extra}");
}

/// A receiver that reports its velocity as ground speed and course (no N/E components)
/// starts the filter at its first fix: the start waits for a velocity from the positions
/// only when the receiver reports none (it had waited 3 s for one that never comes,
/// `VelocityFromPositions` deriving nothing for such a receiver).
#[test]
fn a_receiver_reporting_speed_and_course_starts_at_once() {
    let mut ekf = ThesisEkf::new("t");
    let mut t = 0;
    while t <= 2_000_000 {
        ekf.feed_imu(&imu(t, [0.0; 3], [0.0, 0.0, -9.81])).unwrap();
        t += 10_000;
    }
    let fix = GnssFix {
        t_us: t,
        fix: common::msg::FixType::Fix3D,
        lat_deg: 50.0,
        lon_deg: 14.0,
        height_ellipsoid_m: 300.0,
        ground_speed_mps: Some(0.0),
        course_deg: Some(0.0),
        ..Default::default()
    };
    ekf.feed_gnss(&fix).unwrap();
    assert!(ekf.state_vector().is_some(), "not started at the first fix");
    assert_eq!(ekf.gnss_report().refused.settling, 0);
}
