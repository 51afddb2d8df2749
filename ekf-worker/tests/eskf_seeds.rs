//! The `eskf` on the simulator's full 15-minute `circuit` (thesis sensors) for seeds 1–3:
//! attitude, position, velocity and 3σ containment without outages, and the horizontal
//! error at the end of a 30 s GNSS outage in level flight and one covering a 30° turn —
//! with the true calibration applied (as the sensor board does) and, for comparison, on
//! the **uncalibrated** sensors (gyro/accelerometer scale, misalignment and bias,
//! magnetometer hard and soft iron left in).
//!
//! Bounds are generous (a regression net, not the targets of issue 4, which
//! `eskf_sim.rs` asserts on seed 1). Uncalibrated runs: seed 1 by default, every seed
//! with `ESKF_SEEDS_ALL=1`. Each full run takes about 1 s in the debug profile.

mod eskf_support;

use ekf_worker::eskf::EskfParams;
use eskf_support::sim::{place_outages, run_with, Stats};
use sensor_publisher::sim::{self, ScenarioConfig};

fn circuit(seed: u64) -> ScenarioConfig {
    sim::scenario("circuit", seed)
        .unwrap()
        .with_truth_rate(10.0)
}

struct Figures {
    clean: Stats,
    outages: Stats,
    at: [(f64, f64); 2],
}

fn figures(seed: u64, calibrate: bool) -> Figures {
    let p = EskfParams::default();
    let clean = run_with(circuit(seed), p, &[], 60.0, calibrate);
    let at = place_outages(&clean);
    let outages = run_with(circuit(seed), p, &at, 60.0, calibrate);
    let kind = if calibrate {
        "calibrated"
    } else {
        "UNCALIBRATED"
    };
    let r = clean.rms_figures();
    eprintln!(
        "seed {seed} {kind}: roll {:.3}° pitch {:.3}° yaw {:.3}° pos_h {:.2} m pos_v {:.2} m \
         vel {:.3} m/s 3σ {:.3} (each {:?}); 30 s outage level @{:.0} s → {:.2} m, \
         turn @{:.0} s → {:.2} m; valid at end {}",
        r[0],
        r[1],
        r[2],
        r[3],
        r[4],
        r[5],
        clean.within(),
        clean.inside_share(),
        at[0].0,
        outages.outage_end_h[0],
        at[1].0,
        outages.outage_end_h[1],
        clean.valid_at_end
    );
    Figures { clean, outages, at }
}

fn check_calibrated(seed: u64) {
    let f = figures(seed, true);
    let (c, o) = (&f.clean, &f.outages);
    let ctx = format!("seed {seed}: {} / outages {:?}", c.report(""), f.at);
    assert!(c.valid_at_end && o.valid_at_end, "{ctx}");
    assert!(c.rms(c.roll) <= 0.5 && c.rms(c.pitch) <= 0.5, "{ctx}");
    assert!(c.rms(c.yaw) <= 1.5, "{ctx}");
    assert!(c.rms(c.pos_h) <= 4.0 && c.rms(c.pos_v) <= 5.0, "{ctx}");
    assert!(c.rms(c.vel) <= 0.25, "{ctx}");
    assert!(c.within() >= 0.9, "{ctx}");
    for e in &o.outage_end_h {
        assert!(e.is_finite() && *e <= 25.0, "{ctx}: outage end {e} m");
    }
}

#[test]
fn seed_1_calibrated() {
    check_calibrated(1);
}

#[test]
fn seed_2_calibrated() {
    check_calibrated(2);
}

#[test]
fn seed_3_calibrated() {
    check_calibrated(3);
}

/// Raw sensors: the filter must stay finite and GNSS-bounded; how much worse it is, is
/// printed (the magnetometer's hard/soft iron dominates the heading).
#[test]
fn uncalibrated_sensors() {
    let seeds: &[u64] = if std::env::var("ESKF_SEEDS_ALL").is_ok() {
        &[1, 2, 3]
    } else {
        &[1]
    };
    for &seed in seeds {
        let f = figures(seed, false);
        let c = &f.clean;
        let ctx = c.report(&format!("seed {seed} uncalibrated"));
        assert!(c.n > 8000, "{ctx}");
        assert!(c.valid_at_end, "{ctx}");
        for x in [c.roll, c.pitch, c.yaw, c.pos_h, c.vel] {
            assert!(x.is_finite(), "{ctx}");
        }
        assert!(
            c.rms(c.pos_h) < 10.0,
            "GNSS keeps the position bounded: {ctx}"
        );
    }
}

/// 51 GNSS outages of 30 s spread over the three calibrated flights (starts 200 + 45·k s,
/// k = 0…16, up to nine per run with 60 s of GNSS between them): a single outage per seed
/// ranks estimators poorly (EQUATIONS.md §10), this set pins the typical dead-reckoning
/// error (7.3 m RMS, 17.4 m max here; `ekf-worker replay` on the same flights with one
/// more outage per seed 7.4 / 17.3 m, PX4 EKF2 10.2 / 21.5 m).
#[test]
fn spread_outages_calibrated() {
    let mut ends = Vec::new();
    for seed in [1u64, 2, 3] {
        for first in [200.0, 245.0] {
            let at: Vec<(f64, f64)> = (0..9)
                .map(|k| (first + 90.0 * k as f64, 30.0))
                .filter(|(a, d)| a + d < 990.0)
                .collect();
            let st = run_with(circuit(seed), EskfParams::default(), &at, 60.0, true);
            assert!(st.valid_at_end, "seed {seed}: {}", st.report(""));
            ends.extend(st.outage_end_h.iter().copied());
        }
    }
    let n = ends.len() as f64;
    let rms = (ends.iter().map(|e| e * e).sum::<f64>() / n).sqrt();
    let max = ends.iter().copied().fold(0.0f64, f64::max);
    eprintln!(
        "{} outages of 30 s: end error {rms:.2} m RMS, {max:.2} m max: {ends:.1?}",
        ends.len()
    );
    assert!(ends.iter().all(|e| e.is_finite()), "{ends:?}");
    assert!(rms <= 11.0 && max <= 25.0, "rms {rms} max {max}: {ends:?}");
}
