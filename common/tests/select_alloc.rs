//! The selector's per-solution path allocates nothing while the selection holds: two
//! estimators' solutions at 500 Hz each, with heartbeats at 50 Hz, through
//! [`Selector::on_nav`], `on_heartbeat` and `tick`, counted with a counting global
//! allocator after the first selection. (A switch may allocate: it records its history.)

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering};

use common::msg::{name, HealthState, Heartbeat, NavState, NodeRole, SolutionStatus, TestRatios};
use common::select::Selector;

static ALLOCS: AtomicU64 = AtomicU64::new(0);

struct Counting;

// SAFETY: forwards every call unchanged to `System`.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: the caller's contract.
        unsafe { System.alloc(l) }
    }
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: the caller's contract.
        unsafe { System.alloc_zeroed(l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: the caller's contract.
        unsafe { System.realloc(p, l, n) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        // SAFETY: the caller's contract.
        unsafe { System.dealloc(p, l) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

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
    let a0 = ALLOCS.load(Ordering::Relaxed);
    for k in 2_000..7_000 {
        step(&mut sel, k);
    }
    let allocs = ALLOCS.load(Ordering::Relaxed) - a0;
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
