//! The calibration file `uavnav demo` ships for the simulated unit
//! (`deploy/calibration/sim-unit.toml`, made with `sensor-publisher calibrate` on the
//! simulator's calibration scenarios) loads, validates and matches the simulator's true
//! sensor errors, so the demo shows a calibrated unit.

use sensor_publisher::calib::file::CalibrationFile;
use sensor_publisher::sim::{self, ScenarioKind, Simulation};

#[test]
fn shipped_demo_calibration_matches_the_simulated_unit() {
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../deploy/calibration/sim-unit.toml");
    let cf = CalibrationFile::load(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    // The demo's default flight; the sensor errors are the same in every scenario.
    let truth = Simulation::new(sim::ScenarioConfig::new(ScenarioKind::Circuit, 1))
        .unwrap()
        .true_calibration();
    let a = cf.accel.expect("accel section");
    let g = cf.gyro.expect("gyro section");
    let m = cf.mag.expect("mag section");
    for k in 0..3 {
        assert!(
            (a.bias_mps2[k] - truth.accel_bias_mps2[k]).abs() < 3e-3,
            "accel bias {k}"
        );
        assert!(
            (a.scale[k] - truth.accel.scale[k]).abs() < 3e-4,
            "accel scale {k}"
        );
        assert!((a.misalignment[k] - truth.accel.nonorth[k]).abs() < 3e-4);
        // The turn-on bias; the file's also holds the Earth rate and the bias
        // instability of its static interval (≈ 0.01 °/s).
        assert!(
            (g.bias_rad_s[k] - truth.gyro_bias_rad_s[k]).abs() < 0.03f64.to_radians(),
            "gyro bias {k}"
        );
        assert!(
            (g.scale[k] - truth.gyro.scale[k]).abs() < 5e-4,
            "gyro scale {k}"
        );
        assert!((g.nonorthogonality[k] - truth.gyro.nonorth[k]).abs() < 5e-4);
        for j in 0..3 {
            assert!((g.mounting[k][j] - truth.gyro.mounting[k][j]).abs() < 5e-4);
        }
        assert!((m.hard_iron_ut[k] - truth.mag_hard_iron_ut[k]).abs() < 0.1);
    }
    // Soft iron: the file's W undoes the simulator's (W·W_sim ≈ I; the field strength
    // given to the fit is the calibration site's, so the scale is ~1).
    for i in 0..3 {
        for j in 0..3 {
            let p: f64 = (0..3)
                .map(|k| m.soft_iron[i][k] * truth.mag_soft_iron[k][j])
                .sum();
            let want = if i == j { 1.0 } else { 0.0 };
            assert!((p - want).abs() < 0.01, "W·W_sim[{i}][{j}] = {p}");
        }
    }
}

/// The declination the demo gives the eskf is the simulated field's, east positive: a
/// fixed field's own declination comes back, and the circuit's default field (the World
/// Magnetic Model on the run's start date) has the model's declination at the site —
/// the one the eskf takes from the same model at its first fix.
#[test]
fn simulated_site_declination_is_the_fields() {
    let mut cfg = sim::ScenarioConfig::new(ScenarioKind::Circuit, 1);
    cfg.sensors.mag.field = sim::earth::MagFieldModel::Fixed {
        declination_deg: 7.5,
        inclination_deg: 65.0,
        intensity_ut: 48.0,
    };
    let d = Simulation::new(cfg).unwrap().mag_declination_deg();
    assert!((d - 7.5).abs() < 1e-9, "{d}");
    let cfg = sim::ScenarioConfig::new(ScenarioKind::Circuit, 1);
    let u = cfg.sensors.gnss.utc_start;
    let sim = Simulation::new(cfg).unwrap();
    let [lat, lon, h] = sim.origin();
    let d = sim.mag_declination_deg();
    let utc = common::msg::UtcTime {
        year: u[0],
        month: u[1] as u8,
        day: u[2] as u8,
        hour: 0,
        minute: 0,
        second: 0,
        nanos: 0,
    };
    let m = common::wmm::declination(lat, lon, h, Some(&utc)).unwrap();
    assert!(
        (d - m.deg).abs() < 1e-6,
        "{d} against the model's {}",
        m.deg
    );
    // Central Europe, 2026: east, about 5°.
    assert!((3.0..7.0).contains(&d), "{d}");
}
