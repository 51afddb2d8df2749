//! Shared helpers of the `eskf` integration tests.
#![allow(dead_code)]

pub mod sim;

use ekf_worker::eskf::synth::{self, RunOptions, RunResult, Scenario, SynthConfig, SynthEvent};
use ekf_worker::eskf::{self, Eskf, EskfParams};
use ekf_worker::estimator::Estimator;

/// The default circuit, shortened.
pub fn circuit(seconds: f64, seed: u64) -> Scenario {
    synth::generate(&SynthConfig {
        duration_s: seconds,
        seed,
        ..Default::default()
    })
}

/// Filter parameters matching the synthetic sensors (antenna lever arm set).
pub fn params_for(sc: &Scenario) -> EskfParams {
    let c = &sc.config;
    EskfParams {
        antenna_x: c.antenna_frd_m[0],
        antenna_y: c.antenna_frd_m[1],
        antenna_z: c.antenna_frd_m[2],
        ..Default::default()
    }
}

pub fn filter_for(sc: &Scenario) -> Eskf {
    Eskf::with_params("eskf-test", params_for(sc))
}

pub fn run(
    est: &mut dyn Estimator,
    sc: &Scenario,
    outages: &[(f64, f64)],
    from_s: f64,
) -> RunResult {
    synth::run(
        est,
        sc,
        &RunOptions {
            outages: outages.to_vec(),
            eval_from_s: from_s,
            eval_every: 4,
        },
    )
}

/// Feed events up to (excluding) `t_end_s`, returning the index of the next event.
pub fn feed_until(est: &mut dyn Estimator, sc: &Scenario, start: usize, t_end_s: f64) -> usize {
    let mut i = start;
    while i < sc.events.len() {
        let t = event_time(&sc.events[i]);
        if t as f64 * 1e-6 >= t_end_s {
            break;
        }
        feed(est, &sc.events[i]);
        i += 1;
    }
    i
}

pub fn event_time(e: &SynthEvent) -> u64 {
    match e {
        SynthEvent::Imu(s, _) => s.t_us,
        SynthEvent::Gnss(g) => g.t_us,
        SynthEvent::Baro(b) => b.t_us,
        SynthEvent::Mag(m) => m.t_us,
    }
}

pub fn feed(est: &mut dyn Estimator, e: &SynthEvent) -> bool {
    match e {
        SynthEvent::Imu(s, _) => est.feed_imu(s),
        SynthEvent::Gnss(g) => est.feed_gnss(g),
        SynthEvent::Baro(b) => est.feed_baro(b),
        SynthEvent::Mag(m) => est.feed_mag(m),
    }
    .is_ok()
}

/// Horizontal error (m) of the current output against the truth at IMU index `k`.
pub fn horiz_error(est: &dyn Estimator, sc: &Scenario, k: usize) -> f64 {
    let s = est.state();
    let (la0, lo0, h0) = sc.config.origin;
    let tr = &sc.truth[k];
    let rn = 6_366_000.0 + h0;
    let n = (s.lat_deg - la0).to_radians() * rn;
    let e = (s.lon_deg - lo0).to_radians() * (6_390_000.0 + h0) * la0.to_radians().cos();
    ((n - tr.p_ned_m[0]).powi(2) + (e - tr.p_ned_m[1]).powi(2)).sqrt()
}

/// Index into the truth of the last IMU event before event index `i`.
pub fn last_truth_index(sc: &Scenario, i: usize) -> usize {
    sc.events[..i]
        .iter()
        .rev()
        .find_map(|e| match e {
            SynthEvent::Imu(_, k) => Some(*k),
            _ => None,
        })
        .unwrap_or(0)
}

pub fn new_default() -> Eskf {
    eskf::new("eskf-test")
}
