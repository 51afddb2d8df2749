//! Side-by-side time of the `eskf` and the `px4` variant (PX4 EKF2) on the same
//! 15-minute synthetic circuit, whole-flight replay and blocks of 20 IMU samples after
//! 120 s — a quick check for builds with the `px4` feature; the figures of record come
//! from `benches/estimators.rs` in release. Ignored by default (it measures, and in the
//! debug profile the vendored C++ is optimised more than our code):
//! `cargo test -p ekf-worker --no-default-features --features px4 --test eskf_vs_px4_speed -- --ignored --nocapture`.
#![cfg(feature = "px4")]

mod eskf_support;

use std::hint::black_box;
use std::time::Instant;

use ekf_worker::eskf::synth::SynthEvent;
use ekf_worker::estimator::Estimator;
use eskf_support::*;

fn replay(make: &dyn Fn() -> Box<dyn Estimator>, events: &[SynthEvent]) -> (f64, f64) {
    let mut best = f64::INFINITY;
    let mut lat = f64::NAN;
    for _ in 0..3 {
        let mut e = make();
        let t0 = Instant::now();
        for ev in events {
            feed(e.as_mut(), ev);
        }
        best = best.min(t0.elapsed().as_secs_f64());
        lat = e.state().lat_deg;
    }
    (best, lat)
}

#[test]
#[ignore]
fn eskf_and_px4_on_the_same_circuit() {
    let sc = synth_circuit_900s();
    let n = sc
        .events
        .iter()
        .filter(|e| matches!(e, SynthEvent::Imu(..)))
        .count() as f64;
    let eskf = || ekf_worker::registry::create("eskf", "e").unwrap();
    let px4 = || ekf_worker::registry::create("px4", "p").unwrap();
    let (te, la_e) = replay(&eskf, &sc.events);
    let (tp, la_p) = replay(&px4, &sc.events);
    println!(
        "whole replay, {n} IMU samples: eskf {:.0}/s, px4 {:.0}/s, ratio {:.2}",
        n / te,
        n / tp,
        tp / te
    );
    // Blocks of 20 IMU samples after 120 s on clones of warmed filters.
    let block = |make: &dyn Fn() -> Box<dyn Estimator>| {
        let mut e = make();
        let i = feed_until(e.as_mut(), &sc, 0, 120.0);
        let imu: Vec<_> = sc.events[i..]
            .iter()
            .filter_map(|x| match x {
                SynthEvent::Imu(s, _) => Some(*s),
                _ => None,
            })
            .take(2_000)
            .collect();
        // Time 2 000 consecutive IMU samples (no aiding fed): per predict step.
        let t0 = Instant::now();
        for s in &imu {
            let _ = black_box(e.feed_imu(s));
        }
        t0.elapsed().as_secs_f64() / imu.len() as f64
    };
    let (se, sp) = (block(&eskf), block(&px4));
    println!(
        "per IMU step (no aiding due): eskf {:.3} µs, px4 {:.3} µs",
        se * 1e6,
        sp * 1e6
    );
    assert!(la_e.is_finite() && la_p.is_finite());
}

fn synth_circuit_900s() -> ekf_worker::eskf::synth::Scenario {
    ekf_worker::eskf::synth::generate(&ekf_worker::eskf::synth::SynthConfig {
        duration_s: 900.0,
        seed: 42,
        antenna_frd_m: [0.0; 3],
        ..Default::default()
    })
}
