//! The selector's per-solution path allocates nothing while the selection holds: two
//! estimators' solutions at 500 Hz each, with heartbeats at 50 Hz, through
//! [`Selector::on_nav`], `on_heartbeat` and `tick`, counted on the test's thread
//! (`testkit::CountingAlloc`) after the first selection. (A switch may allocate: it records its history.)

use common::msg::{name, HealthState, Heartbeat, NavState, NodeRole, SolutionStatus, TestRatios};
use common::select::Selector;

#[global_allocator]
static GLOBAL: testkit::CountingAlloc = testkit::CountingAlloc;

fn nav(id: &str, variant: &str, t_us: u64, ratio: f32) -> NavState {
    NavState {
        t_us,
        estimator_id: name(id).unwrap(),
        variant: name(variant).unwrap(),
        status: SolutionStatus::Valid,
        quat_nb: [1.0, 0.0, 0.0, 0.0],
        test_ratios: TestRatios {
            gnss_pos: Some(ratio),
            gnss_vel: Some(ratio),
            height: Some(ratio),
            ..Default::default()
        },
        ..Default::default()
    }
}

#[test]
fn a_solution_costs_no_allocation_while_the_selection_holds() {
    let mut sel = Selector::default();
    let cands = [("eskf-a", "eskf"), ("thesis-a", "thesis")];
    let hbs: Vec<Heartbeat> = cands
        .iter()
        .map(|(id, _)| Heartbeat {
            node: name(id).unwrap(),
            role: NodeRole::EkfWorker,
            state: HealthState::Ok,
            ..Default::default()
        })
        .collect();
    let mut out = 0u64;
    let mut step = |sel: &mut Selector, k: u64| {
        let now = k * 2_000;
        for (i, (id, v)) in cands.iter().enumerate() {
            // Test ratios that move, so the hysteresis comparison runs its arithmetic.
            let ratio = 0.2 + 0.1 * ((k + i as u64) % 7) as f32;
            if sel.on_nav(now, &nav(id, v, now, ratio)).is_some() {
                out += 1;
            }
            if k % 10 == 0 {
                sel.on_heartbeat(now, &hbs[i]);
            }
        }
        sel.tick(now);
    };
    // Warm up: both candidates known, the first selection made.
    for k in 0..2_000 {
        step(&mut sel, k);
    }
    let selected = sel.selected().map(str::to_string);
    let switches = sel.switches();
    testkit::count_allocations_here();
    let a0 = testkit::allocations();
    for k in 2_000..7_000 {
        step(&mut sel, k);
    }
    let allocs = testkit::allocations() - a0;
    eprintln!(
        "{out} solutions forwarded, selected {:?}, {} switches: {allocs} allocations in 5000 steps",
        sel.selected(),
        sel.switches()
    );
    assert!(selected.is_some() && out > 5_000, "{selected:?} {out}");
    assert_eq!(
        sel.switches(),
        switches,
        "the selection must hold for this count"
    );
    assert_eq!(allocs, 0, "{allocs} allocations for 10 000 solutions");
}
