//! Every variant reports how it used its GNSS input (`Estimator::gnss_report`): a fix it
//! did not use is counted under a reason it can name, and fields the replay format allows
//! to be empty (accuracies, satellite count, vertical velocity) do not stop it from fusing.

mod eskf_support;

use common::msg::{FixType, NavFlags};
use ekf_worker::estimator::Estimator;
use ekf_worker::registry;
use eskf_support::sim::Cal;
use sensor_publisher::sim::{self, SimEvent};

/// Feed `variant` 90 s of the circuit with every optional GNSS field empty and the fix
/// type degraded to 2-D for 10 s; return the estimator and whether position was valid
/// within 5 s of the first 3-D fix (plus the settling time of 2 s for the `eskf`).
fn run(variant: &str) -> (Box<dyn Estimator>, Option<f64>) {
    let cfg = sim::scenario("circuit", 5)
        .unwrap()
        .with_duration(90.0)
        .with_truth_rate(10.0);
    let s = sim::Simulation::new(cfg).unwrap();
    let cal = Cal::of(&s);
    let mut f = registry::create(variant, "r").unwrap();
    let mut first = None::<u64>;
    let mut valid_after = None;
    for mut ev in s {
        cal.apply(&mut ev);
        match &ev {
            SimEvent::Imu(x) => {
                let _ = f.feed_imu(x);
                let st = f.state();
                if let (Some(t0), None) = (first, valid_after) {
                    if st.flags.has(NavFlags::POSITION_VALID) {
                        valid_after = Some(x.t_us.saturating_sub(t0) as f64 * 1e-6);
                    }
                }
            }
            SimEvent::Mag(x) => {
                let _ = f.feed_mag(x);
            }
            SimEvent::Baro(x) => {
                let _ = f.feed_baro(x);
            }
            SimEvent::Gnss { fix, .. } => {
                let mut g = *fix;
                g.hacc_m = None;
                g.vacc_m = None;
                g.sacc_mps = None;
                g.vel_d_mps = None;
                g.num_sv = 0;
                let t = g.t_us as f64 * 1e-6;
                if (60.0..70.0).contains(&t) {
                    g.fix = FixType::Fix2D;
                }
                if g.fix.is_3d() {
                    first.get_or_insert(g.t_us);
                }
                let _ = f.feed_gnss(&g);
            }
            _ => {}
        }
    }
    (f, valid_after)
}

#[test]
fn eskf_and_thesis_fuse_fixes_without_optional_fields_and_name_every_refusal() {
    for variant in ["eskf", "thesis"] {
        let (f, valid_after) = run(variant);
        let g = f.gnss_report();
        eprintln!("{variant}: {g:?}, position valid after {valid_after:?} s");
        assert!(
            valid_after.is_some_and(|t| t <= 5.0),
            "{variant}: position valid after {valid_after:?} s"
        );
        assert!(g.fed > 400, "{variant}: {g:?}");
        assert_eq!(g.hacc_unknown, g.fed, "{variant}");
        assert_eq!(g.vd_unknown, g.fed, "{variant}");
        assert_eq!(g.nsv_unknown, g.fed, "{variant}");
        // The 10 s of 2-D fixes are refused for that reason, and nothing for a check
        // whose input was missing.
        assert!(g.refused.no_3d_fix >= 40, "{variant}: {g:?}");
        assert_eq!(g.refused.few_satellites + g.refused.hacc, 0, "{variant}");
        // Every fix fed is either used or refused with a reason (the `eskf` counts each
        // once; the thesis filter counts a fix whose position was rejected but velocity
        // fused as used and refused).
        let accounted = u64::from(g.used) + g.refused.total();
        assert!(accounted >= u64::from(g.fed), "{variant}: {g:?}");
        assert!(g.used as f64 >= 0.8 * g.fed as f64, "{variant}: {g:?}");
    }
}
