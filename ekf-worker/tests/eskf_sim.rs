//! The `eskf` on the project's simulator (`sensor_publisher::sim`): the 15-minute
//! `circuit` with the thesis unit's sensors (ADXRS453, FXOS8700, HSC barometer, GNSS with
//! Gauss–Markov error and 0.1 s latency, piston-engine vibration).
//!
//! The simulator emits the sensors *uncalibrated*, as the devices would; the unit's sensor
//! board applies the calibration (thesis ch. 4) before the estimator sees the data. These
//! tests apply the run's true calibration (a perfect calibration: the bias-instability and
//! noise processes remain), the magnetometer hard/soft-iron correction included, and take
//! the magnetic declination from the site's field (as a WMM lookup would).

mod eskf_support;

use ekf_worker::eskf::EskfParams;
use eskf_support::sim::run;
use sensor_publisher::sim::{self, Fault, ScenarioConfig};

/// The default parameters (data-sheet noise densities, PX4's magnetometer noise, the
/// receiver's error model); `T_MAG`, `T_ACC`, `T_GYR` override for tuning experiments.
fn tuned() -> EskfParams {
    let v = |k: &str, d: f64| {
        std::env::var(k)
            .ok()
            .and_then(|x| x.parse().ok())
            .unwrap_or(d)
    };
    let d = EskfParams::default();
    EskfParams {
        mag_noise: v("T_MAG", d.mag_noise),
        accel_noise: v("T_ACC", d.accel_noise),
        gyro_noise: v("T_GYR", d.gyro_noise),
        ..d
    }
}

fn circuit(seed: u64) -> ScenarioConfig {
    sim::scenario("circuit", seed)
        .unwrap()
        .with_truth_rate(10.0)
}

#[test]
fn eskf_on_the_simulated_circuit() {
    let st = run(circuit(1), tuned(), &[], 60.0);
    eprintln!("{}", st.report("circuit seed 1"));
    assert!(st.valid_at_end);
    assert!(
        st.rms(st.roll) <= 0.3 && st.rms(st.pitch) <= 0.3,
        "{}",
        st.report("")
    );
    assert!(st.rms(st.yaw) <= 1.0, "{}", st.report(""));
    assert!(st.rms(st.vel) <= 0.15, "{}", st.report(""));
    assert!(st.within() >= 0.95, "{}", st.report(""));
}

#[test]
fn eskf_outages_on_the_simulated_circuit() {
    let st = run(circuit(2), tuned(), &[(300.0, 30.0), (520.0, 30.0)], 60.0);
    eprintln!("{}", st.report("circuit seed 2, outages"));
    for e in &st.outage_end_h {
        assert!(*e <= 15.0, "{}", st.report(""));
    }
}

#[test]
fn eskf_rejects_simulated_gnss_faults() {
    let cfg = circuit(3)
        .with_duration(400.0)
        .with_fault(Fault::GnssJump {
            start_s: 250.0,
            duration_s: 5.0,
            offset_ned_m: [300.0, 0.0, 0.0],
        })
        .with_fault(Fault::GnssFrozen {
            start_s: 320.0,
            duration_s: 10.0,
        });
    let st = run(cfg, tuned(), &[], 60.0);
    eprintln!("{}", st.report("circuit seed 3, jump + frozen"));
    assert!(st.rms(st.pos_h) < 5.0, "{}", st.report(""));
}
