//! Physics of the simulator against closed forms.
use sensor_publisher::sim::{self, earth, math, ScenarioKind, SimEvent, Simulation};

fn quat_err_deg(a: [f64; 4], b: [f64; 4]) -> f64 {
    let d = (a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3])
        .abs()
        .min(1.0);
    2.0 * d.acos().to_degrees()
}

#[test]
fn at_rest_specific_force_is_minus_g_and_sensor_recovers_it() {
    let cfg = sim::scenario("static", 3).unwrap().with_duration(60.0);
    let s = Simulation::new(cfg).unwrap();
    let cal = s.true_calibration();
    let o = s.origin();
    let g = earth::normal_gravity(o[0].to_radians(), o[2]);
    let mut tr = s.trajectory();
    for t in [0.0, 10.0, 59.0] {
        let k = tr.at(t);
        let f = k.specific_force_body_mps2;
        assert!(f[0].abs() < 1e-9 && f[1].abs() < 1e-9, "{f:?}");
        assert!((f[2] + g).abs() < 1e-9, "{f:?} vs {g}");
    }
    let mut sum = [0.0; 3];
    let mut n = 0.0;
    for ev in s {
        if let SimEvent::Imu(i) = ev {
            let (_, a) = i.rate_and_force();
            for k in 0..3 {
                sum[k] += a[k];
            }
            n += 1.0;
        }
    }
    let mean = sum.map(|x| x / n);
    // Raw mean: −g/S_az·(1 + small) + b_z — far from −g (the true miscalibration).
    assert!((mean[2] + g).abs() > 0.05, "{mean:?}");
    // Through the thesis compensation with the true parameters: −g within 0.5 mg.
    let d = [
        mean[0] - cal.accel_bias_mps2[0],
        mean[1] - cal.accel_bias_mps2[1],
        mean[2] - cal.accel_bias_mps2[2],
    ];
    let t = cal.accel_ts;
    let ap: Vec<f64> = (0..3)
        .map(|i| t[i][0] * d[0] + t[i][1] * d[1] + t[i][2] * d[2])
        .collect();
    let tol = 0.5e-3 * earth::G0;
    assert!(
        ap[0].abs() < tol && ap[1].abs() < tol && (ap[2] + g).abs() < tol,
        "{ap:?}"
    );
}

#[test]
fn coordinated_turns_have_no_lateral_force_and_load_factor_one_over_cos_bank() {
    let s = Simulation::new(sim::scenario("circuit", 1).unwrap()).unwrap();
    let mut tr = s.trajectory();
    let n_expected = 1.0 / 30f64.to_radians().cos();
    let mut steady = 0;
    let mut t = 0.0;
    let mut max_lat = 0.0f64;
    while t < s.duration_s() {
        let k = tr.at(t);
        let f = k.specific_force_body_mps2;
        max_lat = max_lat.max(f[1].abs());
        let e = math::euler_from_dcm(&k.c_nb);
        if (e[0].to_degrees() + 30.0).abs() < 0.1 && k.airspeed_mps > 40.0 {
            steady += 1;
            let n = (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt() / k.gravity_mps2;
            // Along-track force (drag balance, α) and Coriolis change |f| by < 0.2 %.
            assert!(
                (n - n_expected).abs() < 2e-3 * n_expected,
                "t {t}: n {n} vs {n_expected}"
            );
        }
        t += 0.25;
    }
    assert!(steady > 100, "steady-turn samples: {steady}");
    assert!(max_lat < 1e-6, "lateral specific force {max_lat}");
}

#[test]
fn integrated_truth_rates_and_accelerations_reproduce_truth() {
    for name in ["circuit", "multirotor", "gyro-calibration"] {
        let s = Simulation::new(sim::scenario(name, 2).unwrap()).unwrap();
        let mut tr = s.trajectory();
        let dt = 0.005;
        let t_end = s.duration_s().min(420.0);
        let k0 = tr.at(0.0);
        let mut q = math::quat_from_dcm(&k0.c_nb);
        let mut v = k0.vel_ned_mps;
        let (mut lat, mut lon, mut h) = (k0.lat_rad, k0.lon_rad, k0.h_m);
        let mut prev = k0;
        let mut t = 0.0;
        let mut worst_att = 0.0f64;
        while t + dt <= t_end {
            t += dt;
            let k = tr.at(t);
            // Attitude: rotation vector of the mean body rate (relative to NED) over the
            // step, plus the second-order (coning) correction.
            let w0 = prev.rate_nb_body_rad_s;
            let w1 = k.rate_nb_body_rad_s;
            let mut r = [0.0; 3];
            for i in 0..3 {
                r[i] = 0.5 * (w0[i] + w1[i]) * dt;
            }
            let c = [
                w0[1] * w1[2] - w0[2] * w1[1],
                w0[2] * w1[0] - w0[0] * w1[2],
                w0[0] * w1[1] - w0[1] * w1[0],
            ];
            for i in 0..3 {
                r[i] += c[i] * dt * dt / 12.0;
            }
            q = math::quat_mul(q, math::quat_from_rotvec(r));
            let nq = q.iter().map(|x| x * x).sum::<f64>().sqrt();
            q = q.map(|x| x / nq);
            // Velocity and position: trapezoid.
            let vprev = v;
            for (i, vi) in v.iter_mut().enumerate() {
                *vi += 0.5 * (prev.accel_ned_mps2[i] + k.accel_ned_mps2[i]) * dt;
            }
            let (m0, n0) = earth::radii(lat);
            lat += 0.5 * (vprev[0] + v[0]) / (m0 + h) * dt;
            lon += 0.5 * (vprev[1] + v[1]) / ((n0 + h) * lat.cos()) * dt;
            h -= 0.5 * (vprev[2] + v[2]) * dt;
            worst_att = worst_att.max(quat_err_deg(q, math::quat_from_dcm(&k.c_nb)));
            prev = k;
        }
        let k = tr.at(t);
        let dv = (0..3)
            .map(|i| (v[i] - k.vel_ned_mps[i]).abs())
            .fold(0.0, f64::max);
        let (m, n) = earth::radii(lat);
        let dn = (lat - k.lat_rad) * m;
        let de = (lon - k.lon_rad) * n * lat.cos();
        let dh = h - k.h_m;
        assert!(worst_att < 0.01, "{name}: attitude error {worst_att}°");
        assert!(dv < 1e-3, "{name}: velocity error {dv} m/s");
        assert!(
            dn.abs() < 0.05 && de.abs() < 0.05 && dh.abs() < 0.05,
            "{name}: position error {dn} {de} {dh}"
        );
        // The gyro truth is the NED-relative rate plus Earth and transport rates.
        let wi = k.rate_ib_body_rad_s;
        let wn = k.rate_nb_body_rad_s;
        let diff =
            ((wi[0] - wn[0]).powi(2) + (wi[1] - wn[1]).powi(2) + (wi[2] - wn[2]).powi(2)).sqrt();
        assert!(
            diff > 0.5 * earth::OMEGA_IE && diff < 1.5 * earth::OMEGA_IE + 1e-5,
            "{name}: {diff}"
        );
    }
}

#[test]
fn circuit_is_a_complete_thesis_flight() {
    let s = Simulation::new(sim::scenario("circuit", 7).unwrap()).unwrap();
    assert!(s.duration_s() >= 900.0);
    let o = s.origin();
    let mut tr = s.trajectory();
    let (mut hmax, mut vmax) = (0.0f64, 0.0f64);
    let mut t = 0.0;
    while t < s.duration_s() {
        let k = tr.at(t);
        hmax = hmax.max(k.h_m - o[2]);
        vmax = vmax.max(k.airspeed_mps);
        assert!(k.h_m - o[2] > -1e-3, "below the field at {t}");
        t += 1.0;
    }
    let end = tr.at(s.duration_s());
    assert!((hmax - 250.0).abs() < 0.01, "{hmax}");
    assert!((45.0..=60.0).contains(&vmax), "{vmax}");
    assert!(
        (end.h_m - o[2]).abs() < 1e-3 && end.airspeed_mps < 1e-6,
        "landed: {} {}",
        end.h_m - o[2],
        end.airspeed_mps
    );
}

#[test]
fn every_scenario_runs_and_validates() {
    use common::msg::Validate;
    for kind in ScenarioKind::ALL {
        let cfg = sim::ScenarioConfig::new(kind, 5).with_duration(20.0);
        let mut n = 0;
        for ev in Simulation::new(cfg).unwrap() {
            match &ev {
                SimEvent::Imu(s) => s.validate().unwrap(),
                SimEvent::Mag(s) => s.validate().unwrap(),
                SimEvent::Baro(s) => s.validate().unwrap(),
                SimEvent::Gnss { fix, .. } => fix.validate().unwrap(),
                SimEvent::Truth(t) => assert!(t.quat_nb.iter().all(|x| x.is_finite())),
                SimEvent::Raw(_) => {}
            }
            n += 1;
        }
        // The fixed-wing's telemetry streams are slow (10 Hz IMU): ~700 events in 20 s.
        let min = if kind == ScenarioKind::FixedWing {
            500
        } else {
            1000
        };
        assert!(n > min, "{kind:?}: {n}");
    }
    assert!(sim::scenario("nope", 1).is_err());
}

#[test]
fn accel_calibration_covers_36_orientations() {
    let s = Simulation::new(sim::scenario("accel-calibration", 1).unwrap()).unwrap();
    let mut tr = s.trajectory();
    let mut dirs = Vec::new();
    for st in s.static_intervals() {
        let k = tr.at(0.5 * (st.start_s + st.end_s));
        let f = k.specific_force_body_mps2;
        let n = (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt();
        dirs.push(f.map(|x| x / n));
    }
    // Distinct gravity directions in body axes.
    let mut distinct: Vec<[f64; 3]> = Vec::new();
    for d in dirs {
        if distinct
            .iter()
            .all(|e| (0..3).map(|i| (e[i] - d[i]).powi(2)).sum::<f64>() > 1e-4)
        {
            distinct.push(d);
        }
    }
    assert!(distinct.len() >= 30, "{}", distinct.len());
    for ax in 0..3 {
        assert!(
            distinct.iter().any(|d| d[ax] > 0.99) && distinct.iter().any(|d| d[ax] < -0.99),
            "axis {ax}"
        );
    }
}

#[test]
fn survey_and_multirotor_flights_take_off_and_land() {
    for (name, h_top, v_top) in [("uav-survey", 150.0, 20.0), ("multirotor", 17.0, 5.0)] {
        let s = Simulation::new(sim::scenario(name, 1).unwrap()).unwrap();
        let o = s.origin();
        let mut tr = s.trajectory();
        let (mut hmax, mut vmax, mut bank_max) = (0.0f64, 0.0f64, 0.0f64);
        let mut t = 0.0;
        while t < s.duration_s() {
            let k = tr.at(t);
            hmax = hmax.max(k.h_m - o[2]);
            vmax = vmax.max(k.airspeed_mps);
            bank_max = bank_max.max(math::euler_from_dcm(&k.c_nb)[0].to_degrees().abs());
            assert!(k.h_m - o[2] > -1e-3, "{name}: below ground at {t}");
            t += 0.5;
        }
        let end = tr.at(s.duration_s());
        assert!((hmax - h_top).abs() < 0.05, "{name}: top {hmax}");
        assert!((vmax - v_top).abs() < 0.5, "{name}: speed {vmax}");
        assert!(
            (end.h_m - o[2]).abs() < 1e-3 && end.airspeed_mps < 1e-6,
            "{name}: not landed"
        );
        if name == "uav-survey" {
            assert!((bank_max - 45.0).abs() < 0.5, "{name}: bank {bank_max}");
        }
    }
}
