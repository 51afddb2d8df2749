//! The `eskf` is allocation-free per step: a counting global allocator shows that feeding
//! IMU, GNSS, barometer and magnetometer samples (with fusion on the delayed horizon,
//! output corrections and periodic re-propagation) and reading the state allocate nothing
//! once the filter runs.

mod eskf_support;

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use common::msg::SolutionStatus;
use ekf_worker::estimator::Estimator;
use eskf_support::*;

/// Counts allocations made by the thread that armed it (other test threads may run).
struct Counting;

static ARMED: AtomicBool = AtomicBool::new(false);
static ALLOCS: AtomicU64 = AtomicU64::new(0);

thread_local! {
    static MINE: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

fn counting_here() -> bool {
    ARMED.load(Ordering::Relaxed) && MINE.try_with(|m| m.get()).unwrap_or(false)
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if counting_here() {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if counting_here() {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn steps_and_fusions_do_not_allocate() {
    let sc = circuit(150.0, 7);
    let mut f = filter_for(&sc);
    // Alignment, GNSS settling and the first resets happen before counting.
    let i = feed_until(&mut f, &sc, 0, 60.0);
    assert_eq!(f.state().status, SolutionStatus::Valid);
    let steps0 = f.counters().filter_steps;
    let fused0 = f.counters().mag_3d;
    MINE.with(|m| m.set(true));
    ARMED.store(true, Ordering::SeqCst);
    // The counter sees an allocation of this thread.
    drop(std::hint::black_box(Vec::<u8>::with_capacity(16)));
    assert_eq!(
        ALLOCS.swap(0, Ordering::SeqCst),
        1,
        "the counting allocator works"
    );
    let mut fed = 0usize;
    let mut last = None;
    // 90 s: every aiding source, a straight leg and turns.
    for e in &sc.events[i..] {
        feed(&mut f, e);
        fed += 1;
        if fed % 10 == 0 {
            last = Some(f.state());
        }
    }
    ARMED.store(false, Ordering::SeqCst);
    let n = ALLOCS.load(Ordering::SeqCst);
    let steps = f.counters().filter_steps - steps0;
    let fused = f.counters().mag_3d - fused0;
    println!("{fed} events, {steps} filter steps, {fused} mag fusions: {n} allocations");
    assert!(steps > 8_000 && fused > 4_000, "{steps} {fused}");
    assert_eq!(last.unwrap().status, SolutionStatus::Valid);
    assert_eq!(n, 0, "allocations while running");
}
