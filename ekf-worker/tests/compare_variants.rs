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
//! (`THESIS_COV_DT_S` overrides the thesis filter's covariance time step.)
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
    let rms = |v: &[f64]| (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt();
    let max = |v: &[f64]| v.iter().copied().fold(0.0, f64::max);
    for v in variants.split(',') {
        // roll, pitch, yaw, pos_h, pos_v, vel (per-seed RMS), level and turn outage ends.
        let mut fig: [Vec<f64>; 8] = Default::default();
        let mut inside = [0.0f64; 9];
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
        }
        eprintln!(
            "{v}, seeds {s0}–{}: roll {:.3}° pitch {:.3}° heading {:.3}° pos h {:.2} m pos v {:.2} m vel {:.3} m/s | \
             30 s outage level {:.2} / {:.2} m, turn {:.2} / {:.2} m (RMS / max) | 3σ N/E/D vN/vE/vD r/p/y {inside:.3?}",
            s0 + n - 1,
            rms(&fig[0]), rms(&fig[1]), rms(&fig[2]), rms(&fig[3]), rms(&fig[4]), rms(&fig[5]),
            rms(&fig[6]), max(&fig[6]), rms(&fig[7]), max(&fig[7]),
        );
    }
}
