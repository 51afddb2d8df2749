//! Pieces shared by `uavnav-latency-bench` and `uavnav-null-stage`: a counting global
//! allocator, per-process counters read from `/proc`, and the allocation query both
//! answer.
//!
//! Allocation counting: a binary installs [`CountingAlloc`] as its `#[global_allocator]`
//! and [`allocations`] reads the running totals (two relaxed atomic additions per
//! allocation, nothing on free). A null stage answers `cmd/<node>/allocs` with
//! [`AllocCounts`] as JSON so the bench can difference two readings and divide by the
//! messages in between.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering};

static ALLOCS: AtomicU64 = AtomicU64::new(0);
static BYTES: AtomicU64 = AtomicU64::new(0);

/// The system allocator, counting allocations (`alloc`, `alloc_zeroed`, `realloc`).
pub struct CountingAlloc;

// SAFETY: every call is forwarded unchanged to `System`; the counters have no effect on
// the memory handed out.
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        BYTES.fetch_add(layout.size() as u64, Ordering::Relaxed);
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        BYTES.fetch_add(layout.size() as u64, Ordering::Relaxed);
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        BYTES.fetch_add(new_size as u64, Ordering::Relaxed);
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
}

/// Allocation totals of this process (zero unless [`CountingAlloc`] is the global
/// allocator).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct AllocCounts {
    /// Allocations (including reallocations) since start.
    pub allocs: u64,
    /// Bytes requested by them.
    pub bytes: u64,
}

/// The running totals.
pub fn allocations() -> AllocCounts {
    AllocCounts {
        allocs: ALLOCS.load(Ordering::Relaxed),
        bytes: BYTES.load(Ordering::Relaxed),
    }
}

/// CPU time and context switches of a process, summed over its threads.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ProcCounters {
    /// Time on a CPU, ns (`/proc/<pid>/task/*/schedstat`, field 1).
    pub cpu_ns: u64,
    /// Voluntary context switches (the thread blocked: a wait, a sleep, a read).
    pub voluntary: u64,
    /// Involuntary context switches (preempted).
    pub involuntary: u64,
}

/// Read [`ProcCounters`] of `pid` (`None` if the process is gone). Threads that ended
/// between two readings are missing from the second; over a steady-state window a
/// pipeline process starts and ends none.
pub fn proc_counters(pid: u32) -> Option<ProcCounters> {
    let dir = std::fs::read_dir(format!("/proc/{pid}/task")).ok()?;
    let mut c = ProcCounters::default();
    for t in dir.flatten() {
        let p = t.path();
        if let Ok(s) = std::fs::read_to_string(p.join("schedstat")) {
            c.cpu_ns += s
                .split_whitespace()
                .next()
                .and_then(|x| x.parse::<u64>().ok())
                .unwrap_or(0);
        }
        if let Ok(s) = std::fs::read_to_string(p.join("status")) {
            for l in s.lines() {
                let num = |l: &str| {
                    l.split(':')
                        .nth(1)
                        .and_then(|v| v.trim().parse::<u64>().ok())
                        .unwrap_or(0)
                };
                if l.starts_with("voluntary_ctxt_switches") {
                    c.voluntary += num(l);
                } else if l.starts_with("nonvoluntary_ctxt_switches") {
                    c.involuntary += num(l);
                }
            }
        }
    }
    Some(c)
}

/// Machine-wide CPU time from `/proc/stat`: (busy, steal, total) in ticks. Steal is time
/// the hypervisor gave this VM's CPUs to someone else.
pub fn machine_ticks() -> Option<(u64, u64, u64)> {
    let s = std::fs::read_to_string("/proc/stat").ok()?;
    let v: Vec<u64> = s
        .lines()
        .next()?
        .split_whitespace()
        .skip(1)
        .filter_map(|x| x.parse().ok())
        .collect();
    // user nice system idle iowait irq softirq steal …
    let get = |i: usize| v.get(i).copied().unwrap_or(0);
    let total: u64 = v.iter().take(8).sum();
    let busy = get(0) + get(1) + get(2) + get(5) + get(6);
    Some((busy, get(7), total))
}

/// The `p` quantile (0–1) of sorted values (nearest rank); NaN when empty.
pub fn quantile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

/// Median of values (NaN ignored; NaN when none).
pub fn median(v: &[f64]) -> f64 {
    let mut s: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    s.sort_by(f64::total_cmp);
    if s.is_empty() {
        return f64::NAN;
    }
    let n = s.len();
    if n % 2 == 1 {
        s[n / 2]
    } else {
        (s[n / 2 - 1] + s[n / 2]) / 2.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_and_medians() {
        let v = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert_eq!(quantile(&v, 0.5), 3.0);
        assert_eq!(quantile(&v, 1.0), 5.0);
        assert!(quantile(&[], 0.5).is_nan());
        assert_eq!(median(&[3.0, 1.0, f64::NAN, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0]), 2.5);
        assert!(median(&[]).is_nan());
    }

    #[test]
    fn own_process_counters() {
        let c = proc_counters(std::process::id()).unwrap();
        assert!(c.cpu_ns > 0);
        assert!(proc_counters(u32::MAX).is_none());
        let (busy, _, total) = machine_ticks().unwrap();
        assert!(total >= busy && total > 0);
    }
}
