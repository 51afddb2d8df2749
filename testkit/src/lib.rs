//! Test support shared by uavnav's integration tests (a dev-dependency only).
//!
//! The pipeline tests of several crates start the real binaries (`sensor-publisher`,
//! `ekf-worker`, `can-gateway`, `uavnav-ground`) around a Zenoh hub on a free loopback
//! port. This crate is the one place for what they share:
//!
//! - [`free_port`]: a free TCP port on 127.0.0.1.
//! - [`bin_dir`] / [`zenoh_bin`]: the workspace's binaries beside the running test
//!   (`target/<profile>/deps/<test>` → `target/<profile>/<name>`), or in `UAVNAV_BIN_DIR`,
//!   checked to be built with their `zenoh` feature — a build with `--no-default-features`
//!   leaves a Zenoh-less binary there, and a test must say so instead of timing out.
//! - [`Procs`]: child processes with one log file each, signalled by name, killed and
//!   reaped when the test ends (also when it panics).
//! - [`wait_for`] and [`dump_logs`]: polling with a timeout that shows the processes' logs;
//!   [`wait_progress`] for work whose speed varies (an emulator): it gives up only when a
//!   progress measure stops growing.

use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

pub use nix::sys::signal::Signal;

/// A TCP port on 127.0.0.1 that was free a moment ago.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("bind 127.0.0.1:0")
}

/// Where the workspace's binaries are: `UAVNAV_BIN_DIR` if set (a copy of the binaries,
/// when the target directory is shared with builds of other feature sets), else the
/// profile directory of the running test executable.
pub fn bin_dir() -> PathBuf {
    match std::env::var_os("UAVNAV_BIN_DIR") {
        Some(d) => PathBuf::from(d),
        None => std::env::current_exe()
            .ok()
            .and_then(|e| e.parent()?.parent().map(Path::to_path_buf))
            .expect("locate the target directory of this test"),
    }
}

/// The sub-command whose `--help` lists `--connect` when `name` is built with Zenoh.
fn zenoh_probe(name: &str) -> &'static [&'static str] {
    match name {
        "ekf-worker" => &["run"],
        "uavnav-ground" => &["record"],
        _ => &[],
    }
}

/// The binary `name` from [`bin_dir`], checked to exist and to be built with its `zenoh`
/// feature. The error says how to build it.
pub fn zenoh_bin(name: &str) -> Result<PathBuf, String> {
    let p = bin_dir().join(name);
    if !p.exists() {
        return Err(format!(
            "{} is missing: build it first (`cargo build -p {name}`) or set UAVNAV_BIN_DIR",
            p.display()
        ));
    }
    let probe = zenoh_probe(name);
    let out = Command::new(&p)
        .args(probe)
        .arg("--help")
        .output()
        .map_err(|e| format!("{}: {e}", p.display()))?;
    let help = String::from_utf8_lossy(&out.stdout);
    if !help.contains("--connect") {
        return Err(format!(
            "{} was built without Zenoh (`{name} {} --help` has no `--connect`): rebuild it \
             with its default features (`cargo build -p {name}`)",
            p.display(),
            probe.join(" ")
        ));
    }
    Ok(p)
}

/// Child processes by name, each writing stdout and stderr to `<log_dir>/<name>.log`
/// (appended, so a restarted process keeps its earlier lines); all are killed and reaped
/// when this is dropped.
#[derive(Debug, Default)]
pub struct Procs {
    children: Vec<(String, Child)>,
}

impl Procs {
    /// No processes yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Start `exe args…` as `name` (`RUST_LOG=info,zenoh=warn`, stdin closed).
    pub fn spawn<S: AsRef<OsStr>>(&mut self, name: &str, exe: &Path, args: &[S], log_dir: &Path) {
        let log = std::fs::File::options()
            .create(true)
            .append(true)
            .open(log_dir.join(format!("{name}.log")))
            .unwrap_or_else(|e| panic!("log file for {name}: {e}"));
        let child = Command::new(exe)
            .args(args)
            .env("RUST_LOG", "info,zenoh=warn")
            .stdin(Stdio::null())
            .stdout(log.try_clone().expect("clone log file"))
            .stderr(log)
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {}: {e}", exe.display()));
        self.children.push((name.into(), child));
    }

    /// The process `name`.
    pub fn child(&mut self, name: &str) -> &mut Child {
        match self.children.iter_mut().find(|(n, _)| n == name) {
            Some((_, c)) => c,
            None => panic!("no process `{name}`"),
        }
    }

    /// Process id of `name`.
    pub fn pid(&self, name: &str) -> Option<u32> {
        self.children
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, c)| c.id())
    }

    /// Send `sig` to `name`.
    pub fn signal(&self, name: &str, sig: Signal) {
        let pid = self
            .pid(name)
            .unwrap_or_else(|| panic!("no process `{name}`"));
        let pid = nix::unistd::Pid::from_raw(pid as i32);
        nix::sys::signal::kill(pid, sig).unwrap_or_else(|e| panic!("kill -{sig} {name}: {e}"));
    }

    /// SIGKILL `name` and reap it; it is forgotten.
    pub fn kill(&mut self, name: &str) {
        if let Some(i) = self.children.iter().position(|(n, _)| n == name) {
            let (_, mut c) = self.children.remove(i);
            let _ = c.kill();
            let _ = c.wait();
        }
    }

    /// Wait up to `timeout` for `name` to exit.
    pub fn wait_exit(&mut self, name: &str, timeout: Duration) -> ExitStatus {
        let t0 = Instant::now();
        loop {
            if let Some(s) = self.child(name).try_wait().expect("try_wait") {
                return s;
            }
            assert!(t0.elapsed() < timeout, "{name} did not exit in {timeout:?}");
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// The first process that has exited, with its status.
    pub fn exited(&mut self) -> Option<(String, ExitStatus)> {
        self.children
            .iter_mut()
            .find_map(|(n, c)| c.try_wait().ok().flatten().map(|s| (n.clone(), s)))
    }
}

impl Drop for Procs {
    fn drop(&mut self) {
        for (_, c) in &mut self.children {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// The log of process `name` started by [`Procs::spawn`] with `log_dir` `dir` (empty
/// while it does not exist).
pub fn log_of(dir: &Path, name: &str) -> String {
    std::fs::read_to_string(dir.join(format!("{name}.log"))).unwrap_or_default()
}

/// Wait until `name`'s log contains `needle`; after `timeout`, panic with that log.
pub fn wait_log(dir: &Path, name: &str, needle: &str, timeout: Duration) {
    let t0 = Instant::now();
    while !log_of(dir, name).contains(needle) {
        assert!(
            t0.elapsed() < timeout,
            "{name} did not log `{needle}`:\n{}",
            log_of(dir, name)
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Print the last 20 lines of every file in `dir` to stderr (the processes' logs).
pub fn dump_logs(dir: &Path) {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return;
    };
    for e in rd.flatten() {
        let t = std::fs::read_to_string(e.path()).unwrap_or_default();
        let tail: Vec<_> = t.lines().rev().take(20).collect();
        eprintln!("---- {} (last lines)", e.path().display());
        for l in tail.into_iter().rev() {
            eprintln!("{l}");
        }
    }
}

/// Poll `f` every 50 ms until it is true; after `timeout`, show the logs in `log_dir` and
/// panic naming `what`.
pub fn wait_for(log_dir: &Path, what: &str, timeout: Duration, mut f: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !f() {
        if t0.elapsed() > timeout {
            dump_logs(log_dir);
            panic!("timed out after {timeout:?} waiting for {what}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Poll `f` every 50 ms until it reports done, for as long as it keeps making progress:
/// `f` returns `(done, progress)` with a progress measure that grows while the work goes
/// on (frames received, the newest time stamp). Panics, with the logs of `log_dir`, when
/// the measure has not grown for `stall` or after `cap` in all. For emulators and loaded
/// machines whose speed varies by an order of magnitude from run to run.
pub fn wait_progress(
    log_dir: &Path,
    what: &str,
    stall: Duration,
    cap: Duration,
    mut f: impl FnMut() -> (bool, u64),
) {
    let t0 = Instant::now();
    let (mut best, mut t_best) = (None::<u64>, Instant::now());
    loop {
        let (done, progress) = f();
        if done {
            return;
        }
        if best.is_none_or(|b| progress > b) {
            best = Some(progress);
            t_best = Instant::now();
        }
        if t_best.elapsed() > stall || t0.elapsed() > cap {
            dump_logs(log_dir);
            panic!(
                "gave up waiting for {what} after {:?}: no progress for {:?} (cap {cap:?})",
                t0.elapsed(),
                t_best.elapsed()
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wait_progress_returns_when_done_and_gives_up_on_a_stall() {
        let dir = std::env::temp_dir().join(format!("testkit-wp-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut n = 0u64;
        wait_progress(
            &dir,
            "counting",
            Duration::from_secs(5),
            Duration::from_secs(60),
            || {
                n += 1;
                (n >= 5, n)
            },
        );
        assert_eq!(n, 5);
        let d2 = dir.clone();
        let stalled = std::panic::catch_unwind(move || {
            wait_progress(
                &d2,
                "a stall",
                Duration::from_millis(200),
                Duration::from_secs(60),
                || (false, 7),
            )
        });
        let msg = *stalled.unwrap_err().downcast::<String>().unwrap();
        assert!(msg.contains("no progress"), "{msg}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn ports_are_free_and_processes_are_reaped() {
        let p = free_port();
        assert!(std::net::TcpListener::bind(("127.0.0.1", p)).is_ok());
        let dir = std::env::temp_dir().join(format!("testkit-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut procs = Procs::new();
        procs.spawn("sleeper", Path::new("sleep"), &["30"], &dir);
        procs.spawn("echo", Path::new("sh"), &["-c", "echo hello"], &dir);
        assert!(procs.wait_exit("echo", Duration::from_secs(10)).success());
        assert_eq!(
            std::fs::read_to_string(dir.join("echo.log")).unwrap(),
            "hello\n"
        );
        procs.signal("sleeper", Signal::SIGTERM);
        let s = procs.wait_exit("sleeper", Duration::from_secs(10));
        assert!(!s.success());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_missing_binary_is_named() {
        let e = zenoh_bin("no-such-binary-here").unwrap_err();
        assert!(e.contains("no-such-binary-here") && e.contains("cargo build"));
    }
}

/// A counting global allocator for allocation tests. It counts the allocations and
/// reallocations of the threads that called [`count_allocations_here`] — not the test
/// harness's own threads, whose bookkeeping would otherwise land in a steady-state count at
/// random. A test binary installs it with
/// `#[global_allocator] static GLOBAL: testkit::CountingAlloc = testkit::CountingAlloc;`
/// and differences [`allocations`] around the steady state it checks.
pub struct CountingAlloc;

static ALLOCS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

thread_local! {
    static COUNTED: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

fn count() {
    if COUNTED.try_with(|c| c.get()).unwrap_or(false) {
        ALLOCS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    }
}

// SAFETY: every call is forwarded unchanged to `System`; the counter has no effect on the
// memory handed out.
unsafe impl std::alloc::GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, l: std::alloc::Layout) -> *mut u8 {
        count();
        // SAFETY: the caller's contract.
        unsafe { std::alloc::System.alloc(l) }
    }
    unsafe fn alloc_zeroed(&self, l: std::alloc::Layout) -> *mut u8 {
        count();
        // SAFETY: the caller's contract.
        unsafe { std::alloc::System.alloc_zeroed(l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: std::alloc::Layout, n: usize) -> *mut u8 {
        count();
        // SAFETY: the caller's contract.
        unsafe { std::alloc::System.realloc(p, l, n) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: std::alloc::Layout) {
        // SAFETY: the caller's contract.
        unsafe { std::alloc::System.dealloc(p, l) }
    }
}

/// Count this thread's allocations from now on (see [`CountingAlloc`]); panics if the
/// counting allocator is not the global allocator, so a test cannot pass by not counting.
pub fn count_allocations_here() {
    COUNTED.with(|c| c.set(true));
    let before = allocations();
    drop(std::hint::black_box(Vec::<u8>::with_capacity(16)));
    assert_eq!(
        allocations() - before,
        1,
        "testkit::CountingAlloc is not the global allocator"
    );
}

/// Allocations (and reallocations) counted so far.
pub fn allocations() -> u64 {
    ALLOCS.load(std::sync::atomic::Ordering::Relaxed)
}
