//! Side-by-side report of the `eskf`, `px4` and `thesis` variants on the simulator's
//! full `circuit` (true calibration applied, as the sensor board does): roll, pitch,
//! heading, position and velocity RMS, the horizontal error at the end of a 30 s GNSS
//! outage in level flight and one covering a turn (placed as in `eskf_seeds.rs`), and
//! the 3σ containment per axis. It reproduces the tables of EQUATIONS.md §12 and is too
//! slow for CI (about 5 s per seed and variant in the debug profile), so it is ignored:
//!
//! ```text
//! NSEEDS=8 SEED0=1 VARIANTS=eskf,px4,thesis \
//!   cargo test -p ekf-worker --features px4 --test compare_variants -- --ignored --nocapture
//! ```
//!
//! (`THESIS_COV_DT_S` overrides the thesis filter's covariance time step.) `SPREAD=1`
//! adds 17 outages per flight spread over it, classed as level, turn or mixed by the true
//! roll, with their RMS, median, 95th percentile and maximum end errors: one outage of a
//! kind per flight ranks estimators poorly (the end error is dominated by the attitude
//! error at its start, EQUATIONS.md §13).
#![cfg(feature = "px4")]

mod eskf_support;

use ekf_worker::eskf::{Eskf, EskfParams};
use ekf_worker::estimator::{Estimator, ParamValue};
use ekf_worker::px4::Px4Ekf;
use ekf_worker::thesis::ThesisEkf;
use eskf_support::sim::{place_outages, run_estimator, Cal};
use sensor_publisher::sim;

fn make(variant: &str, cal: &Cal) -> Box<dyn Estimator> {
    match variant {
        "eskf" => Box::new(Eskf::with_params(
            "eskf",
            EskfParams {
                mag_declination_deg: cal.decl_deg,
                ..Default::default()
            },
        )),
        "px4" => {
            let mut f = Px4Ekf::new("px4");
            f.set_param("mag_decl_wmm", ParamValue::Bool(false))
                .unwrap();
            f.set_param("mag_declination_deg", ParamValue::F64(cal.decl_deg))
                .unwrap();
            Box::new(f)
        }
        "thesis" => {
            // THESIS_COV_DT_S=0 gives the covariance with every IMU sample (I-19).
            let mut f = ThesisEkf::new("thesis");
            if let Some(dt) = std::env::var("THESIS_COV_DT_S")
                .ok()
                .and_then(|x| x.parse().ok())
            {
                f.set_param("cov_dt_s", ParamValue::F64(dt)).unwrap();
            }
            Box::new(f)
        }
        other => panic!("unknown variant {other} (eskf, px4, thesis)"),
    }
}

fn env_u64(k: &str, d: u64) -> u64 {
    std::env::var(k)
        .ok()
        .and_then(|x| x.parse().ok())
        .unwrap_or(d)
}

#[test]
#[ignore = "a report: several minutes; run with --ignored --nocapture"]
fn variants_side_by_side() {
    let n = env_u64("NSEEDS", 8);
    let s0 = env_u64("SEED0", 1);
    let variants = std::env::var("VARIANTS").unwrap_or_else(|_| "eskf,px4,thesis".into());
    // SPREAD=1 adds 17 outages per flight spread over it (two more runs per seed).
    let spread = std::env::var("SPREAD").is_ok_and(|x| x == "1");
    let rms = |v: &[f64]| (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt();
    let max = |v: &[f64]| v.iter().copied().fold(0.0, f64::max);
    for v in variants.split(',') {
        // roll, pitch, yaw, pos_h, pos_v, vel (per-seed RMS), level and turn outage ends.
        let mut fig: [Vec<f64>; 8] = Default::default();
        let mut inside = [0.0f64; 9];
        // Spread outages' end errors: level, turn, mixed, all.
        let mut ends: [Vec<f64>; 4] = Default::default();
        for seed in s0..s0 + n {
            let cfg = || {
                sim::scenario("circuit", seed)
                    .unwrap()
                    .with_truth_rate(10.0)
            };
            let st = run_estimator(cfg(), |c| make(v, c), &[], 60.0, true);
            let at = place_outages(&st);
            let so = run_estimator(cfg(), |c| make(v, c), &at, 60.0, true);
            assert!(
                st.valid_at_end && so.valid_at_end,
                "{v} seed {seed} not valid at the end"
            );
            let [r, p, y, ph, pv, vel] = st.rms_figures();
            let row = [r, p, y, ph, pv, vel, so.outage_end_h[0], so.outage_end_h[1]];
            eprintln!("{v} seed {seed}: {row:.3?}");
            for (f, x) in fig.iter_mut().zip(row) {
                f.push(x);
            }
            for (c, k) in inside.iter_mut().zip(st.inside) {
                *c += k as f64 / st.n.max(1) as f64 / n as f64;
            }
            if spread {
                for first in [200.0, 245.0] {
                    let at = spread_outages(first);
                    let so = run_estimator(cfg(), |c| make(v, c), &at, 60.0, true);
                    for (&(a, d), &e) in at.iter().zip(&so.outage_end_h) {
                        let roll = &st.true_roll_1hz[a as usize..(a + d) as usize];
                        let k = if roll.iter().all(|r| r.abs() < 2.0) {
                            0
                        } else if roll.iter().any(|r| r.abs() > 20.0) {
                            1
                        } else {
                            2
                        };
                        ends[k].push(e);
                        ends[3].push(e);
                    }
                }
            }
        }
        eprintln!(
            "{v}, seeds {s0}–{}: roll {:.3}° pitch {:.3}° heading {:.3}° pos h {:.2} m pos v {:.2} m vel {:.3} m/s | \
             30 s outage level {:.2} / {:.2} m, turn {:.2} / {:.2} m (RMS / max) | 3σ N/E/D vN/vE/vD r/p/y {inside:.3?}",
            s0 + n - 1,
            rms(&fig[0]), rms(&fig[1]), rms(&fig[2]), rms(&fig[3]), rms(&fig[4]), rms(&fig[5]),
            rms(&fig[6]), max(&fig[6]), rms(&fig[7]), max(&fig[7]),
        );
        if spread {
            for (name, e) in ["level", "turn", "mixed", "all"].iter().zip(&ends) {
                eprintln!(
                    "{v}, seeds {s0}–{}: {} spread outages ({name}): {}",
                    s0 + n - 1,
                    e.len(),
                    quantiles(e)
                );
            }
        }
    }
}

/// 30 s GNSS outages starting at `first`, `first + 90`, … while they end before 990 s:
/// with `first` = 200 and 245 they start every 45 s from 200 s over two runs, with 60 s
/// of GNSS between two outages of one run (the set of `eskf_seeds.rs`).
fn spread_outages(first: f64) -> Vec<(f64, f64)> {
    (0..9)
        .map(|k| (first + 90.0 * k as f64, 30.0))
        .filter(|(a, d)| a + d < 990.0)
        .collect()
}

/// RMS, median, 95th percentile (nearest rank) and maximum of `e`.
fn quantiles(e: &[f64]) -> String {
    if e.is_empty() {
        return "none".into();
    }
    let mut s = e.to_vec();
    s.sort_by(f64::total_cmp);
    let rank = |q: f64| s[((q * s.len() as f64).ceil() as usize).clamp(1, s.len()) - 1];
    let rms = (s.iter().map(|x| x * x).sum::<f64>() / s.len() as f64).sqrt();
    format!(
        "RMS {rms:.2} m, median {:.2} m, p95 {:.2} m, max {:.2} m",
        rank(0.5),
        rank(0.95),
        s[s.len() - 1]
    )
}
