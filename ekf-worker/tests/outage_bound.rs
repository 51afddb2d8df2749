//! How small the horizontal error at the end of a 30 s GNSS outage in straight, level
//! flight can be with the simulator's thesis sensors, for any estimator of IMU and GNSS:
//! the steady-state Kalman filter of the along-track error alone (EQUATIONS.md §13).
//!
//! It is the floor of an IMU + GNSS filter: the magnetometer also carries some tilt
//! information, which this model leaves out (on the circuit the eskf's level-flight
//! outages end 11 % above this floor without the magnetometer and 3 % above it with
//! it, EQUATIONS.md §13).
//!
//! Along track, in level flight with small errors, `δṗ = δv`, `δv̇ = g δθ + w_a`,
//! `δθ̇ = −δb_g + w_g` and `δḃ_g = −δb_g/τ + w_b` (pitch error δθ, gyro bias error δb_g)
//! — the tilt block of the error-state equations (EQUATIONS.md §3) for one horizontal
//! axis. GNSS measures `δp` and `δv` at 5 Hz. For a linear Gaussian model the Kalman
//! filter with the true noises has the smallest error covariance of all estimators, and
//! leaving noise sources out (accelerometer bias, vibration, the slower bias-instability
//! terms, scale factors, the correlated GNSS position error, the cross-track axis) can
//! only make that covariance smaller: the figure is a floor under the along-track
//! error, and so under the horizontal error, of every IMU + GNSS filter on this
//! simulator.

use nalgebra::{Matrix2x4, Matrix4x2, Vector4};
use sensor_publisher::sim::noise::{bias_instability_sigma, BIAS_INSTABILITY_TAUS_S};
use sensor_publisher::sim::sensors::{AccelConfig, GnssConfig, GyroConfig};

type Matrix4 = nalgebra::Matrix4<f64>;

/// Along-track 1σ at the end of an outage of `outage_s` after steady-state GNSS aiding.
fn along_track_floor_m(outage_s: f64) -> f64 {
    let (gyro, accel, gnss) = (
        GyroConfig::default(),
        AccelConfig::default(),
        GnssConfig::default(),
    );
    let g = 9.80665;
    let dt = 0.2; // 5 Hz GNSS
                  // Continuous white-noise densities: gyro ARW (rad/s/√Hz), accelerometer (m/s²/√Hz).
    let q_g = gyro.arw_dps_rthz.to_radians().powi(2);
    let q_a = (accel.noise_ug_rthz * 1e-6 * g).powi(2);
    // Only the fastest bias-instability term (τ = 100 s) of the simulator's gyro bias.
    let tau = BIAS_INSTABILITY_TAUS_S[0];
    let s_b =
        bias_instability_sigma(gyro.arw_dps_rthz, gyro.bias_instability_dph / 3600.0).to_radians();
    let q_b = 2.0 * s_b * s_b / tau;
    // x = [δp, δv, δθ, δb_g]: ẋ = A x + w.
    let mut a = Matrix4::zeros();
    a[(0, 1)] = 1.0;
    a[(1, 2)] = g;
    a[(2, 3)] = -1.0;
    a[(3, 3)] = -1.0 / tau;
    // Φ = exp(A dt) by its series, Q_d = ∫ Φ(s) Q_c Φ(s)ᵀ ds by the trapezoid rule on 20
    // sub-intervals (both converge far below the digits used).
    let expm = |t: f64| {
        let (mut term, mut sum) = (Matrix4::identity(), Matrix4::identity());
        for k in 1..12 {
            term = term * a * t / k as f64;
            sum += term;
        }
        sum
    };
    let qc = Matrix4::from_diagonal(&Vector4::new(0.0, q_a, q_g, q_b));
    let phi = expm(dt);
    let n = 20;
    let mut qd = Matrix4::zeros();
    for i in 0..=n {
        let s = dt * i as f64 / n as f64;
        let w = if i == 0 || i == n { 0.5 } else { 1.0 };
        let e = expm(s);
        qd += e * qc * e.transpose() * (w * dt / n as f64);
    }
    let mut h = Matrix2x4::<f64>::zeros();
    h[(0, 0)] = 1.0;
    h[(1, 1)] = 1.0;
    // GNSS position: its white part only (the correlated part would add error).
    let r = nalgebra::Matrix2::from_diagonal(&nalgebra::Vector2::new(
        gnss.pos_white_ne_m.powi(2),
        gnss.vel_ne_mps.powi(2),
    ));
    let mut p = Matrix4::from_diagonal(&Vector4::new(100.0, 1.0, 1e-4, 1e-8));
    for _ in 0..(3600.0 / dt) as usize {
        p = phi * p * phi.transpose() + qd;
        let s = h * p * h.transpose() + r;
        let k: Matrix4x2<f64> = p * h.transpose() * s.try_inverse().expect("S > 0");
        let ikh = Matrix4::identity() - k * h;
        p = ikh * p * ikh.transpose() + k * r * k.transpose();
    }
    for _ in 0..(outage_s / dt).round() as usize {
        p = phi * p * phi.transpose() + qd;
    }
    p[(0, 0)].sqrt()
}

#[test]
fn thirty_second_outage_floor() {
    let s = along_track_floor_m(30.0);
    // Cross track the equations are the same with roll for pitch (`δv̇ = −g δφ`), the
    // x gyro for the y gyro and the other GNSS axis: the horizontal error of the floor
    // is Rayleigh with σ = s per axis.
    let rms_h = s * 2f64.sqrt();
    let p95_h = s * (-2.0 * 0.05f64.ln()).sqrt();
    let beyond_15 = (-(15.0f64.powi(2)) / (2.0 * s * s)).exp();
    eprintln!(
        "30 s outage in level flight, any IMU + GNSS estimator: along-track 1σ ≥ {s:.2} m; horizontal \
         RMS ≥ {rms_h:.2} m, 95th percentile ≥ {p95_h:.2} m, {:.1} % of outages beyond 15 m",
        100.0 * beyond_15
    );
    // The floor grows with the outage: position error is the double integral of the
    // tilt error, so it is far larger after 30 s than after 10 s.
    let s10 = along_track_floor_m(10.0);
    assert!(s10 < s / 3.0, "10 s {s10} m, 30 s {s} m");
    // With these sensors even the best filter ends more than one level outage in a
    // hundred beyond 15 m: 15 m is a bound on typical errors, not on every outage.
    assert!(s > 4.0 && s < 8.0, "{s} m");
    assert!(beyond_15 > 0.01, "{beyond_15}");
}
