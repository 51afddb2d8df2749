//! Consistency of the `eskf`'s own σ over an ensemble of simulated circuits.
//!
//! The simulator's GNSS position error is Gauss–Markov with τ = 300 s, so one 15-minute
//! flight holds only a few independent samples of it: a single run's 3σ containment is
//! either 100 % or, when the receiver's error wanders past 3σ of its own model, much
//! lower. A filter is consistent when the containment *over many runs* is near 99.7 %;
//! this test averages 24 seeds. It caught the position/GNSS-error covariance of the
//! GNSS reset left uncorrelated (σ_pos too small by √2: east 92.9 %, down 88.0 % over
//! seeds 1–24 before the fix).

mod eskf_support;

use ekf_worker::eskf::EskfParams;
use eskf_support::sim::run;
use sensor_publisher::sim;

#[test]
fn three_sigma_containment_over_24_circuits() {
    const SEEDS: u64 = 24;
    let mut sum = [0.0f64; 9];
    for seed in 1..=SEEDS {
        let cfg = sim::scenario("circuit", seed)
            .unwrap()
            .with_truth_rate(10.0);
        let st = run(cfg, EskfParams::default(), &[], 60.0);
        let c = st.inside.map(|c| c as f64 / st.n.max(1) as f64);
        eprintln!(
            "seed {seed}: pos_h {:.2} m, 3σ N/E/D {:.3}/{:.3}/{:.3} vel {:.3}/{:.3}/{:.3} att {:.3}/{:.3}/{:.3}",
            st.rms(st.pos_h), c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7], c[8]
        );
        for (s, x) in sum.iter_mut().zip(c) {
            *s += x;
        }
    }
    let m = sum.map(|s| s / SEEDS as f64);
    eprintln!("mean 3σ containment N/E/D, vN/vE/vD, roll/pitch/yaw: {m:.3?}");
    let names = ["N", "E", "D", "vN", "vE", "vD", "roll", "pitch", "yaw"];
    for (name, c) in names.iter().zip(m) {
        assert!(c >= 0.95, "{name}: {c:.3} of epochs inside 3σ ({m:.3?})");
    }
}
