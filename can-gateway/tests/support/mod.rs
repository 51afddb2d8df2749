//! Test support shared by the end-to-end tests: pseudo-terminals and an emulated slcan
//! adapter between the gateway's pty and a "bus" pty (acknowledges commands, forwards
//! frames, can inject garbage and be unplugged).
#![allow(dead_code)]

use common::canaerospace::CanFrame;
use common::slcan::{self, Command, Event};
use std::fs::File;
use std::io::{Read, Write};
use std::os::fd::OwnedFd;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// A pseudo-terminal: the master side (non-blocking) and the slave's path.
pub struct Pty {
    pub master: File,
    pub path: PathBuf,
    _slave: OwnedFd,
}

/// A raw pseudo-terminal. Both ends are close-on-exec: `openpty` does not set it, and a
/// child process spawned meanwhile (python, the pipeline's binaries, another test's
/// processes) would otherwise keep the master open, so closing it would not "unplug".
pub fn pty() -> Pty {
    use nix::fcntl::{fcntl, FcntlArg, FdFlag, OFlag};
    use nix::sys::termios::{cfmakeraw, tcgetattr, tcsetattr, SetArg};
    let r = nix::pty::openpty(None, None).expect("openpty");
    let mut t = tcgetattr(&r.slave).unwrap();
    cfmakeraw(&mut t);
    tcsetattr(&r.slave, SetArg::TCSANOW, &t).unwrap();
    fcntl(&r.master, FcntlArg::F_SETFL(OFlag::O_NONBLOCK)).unwrap();
    fcntl(&r.master, FcntlArg::F_SETFD(FdFlag::FD_CLOEXEC)).unwrap();
    fcntl(&r.slave, FcntlArg::F_SETFD(FdFlag::FD_CLOEXEC)).unwrap();
    let path = nix::unistd::ttyname(&r.slave).unwrap();
    Pty {
        master: File::from(r.master),
        path,
        _slave: r.slave,
    }
}

/// Point the symlink `link` at `target` (a stable path that survives "re-plugging").
pub fn relink(link: &Path, target: &Path) {
    let _ = std::fs::remove_file(link);
    std::os::unix::fs::symlink(target, link).unwrap();
}

/// What the emulated adapter saw from the gateway.
#[derive(Default)]
pub struct AdapterLog {
    pub commands: Vec<Command>,
    pub frames: Vec<(Instant, CanFrame)>,
}

/// An emulated slcan adapter between the gateway's pty and the "bus" pty.
pub struct Adapter {
    /// The gateway-side pty; `take()` it to unplug, put a new one to re-plug.
    pub gw: Arc<Mutex<Option<Pty>>>,
    /// Bytes to send to the gateway as if from the adapter.
    pub inject: Arc<Mutex<Vec<u8>>>,
    pub log: Arc<Mutex<AdapterLog>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Adapter {
    /// Start the adapter thread; frames go on to `bus` (python-can's side) if given.
    pub fn start(gw: Pty, mut bus: Option<Pty>) -> Self {
        let gwm = Arc::new(Mutex::new(Some(gw)));
        let inject = Arc::new(Mutex::new(Vec::new()));
        let log = Arc::new(Mutex::new(AdapterLog::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let (g, i, l, s) = (gwm.clone(), inject.clone(), log.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            let mut dec_gw = slcan::Decoder::new();
            let mut dec_bus = slcan::Decoder::new();
            let mut buf = [0u8; 4096];
            while !s.load(Ordering::Relaxed) {
                let mut idle = true;
                {
                    let mut gl = g.lock().unwrap();
                    if let Some(p) = gl.as_mut() {
                        let pending = std::mem::take(&mut *i.lock().unwrap());
                        if !pending.is_empty() {
                            let _ = p.master.write_all(&pending);
                        }
                        if let Ok(n) = p.master.read(&mut buf) {
                            idle = n == 0;
                            let mut acks = 0;
                            let mut fwd = Vec::new();
                            for &b in &buf[..n] {
                                match dec_gw.push(b) {
                                    Some(Event::Command(c)) => {
                                        l.lock().unwrap().commands.push(c);
                                        acks += 1;
                                    }
                                    Some(Event::Frame { frame, .. }) => {
                                        l.lock().unwrap().frames.push((Instant::now(), frame));
                                        let mut line = [0u8; slcan::MAX_LINE];
                                        let k = slcan::encode_frame(&frame, &mut line);
                                        fwd.extend_from_slice(&line[..k]);
                                    }
                                    _ => {}
                                }
                            }
                            for _ in 0..acks {
                                let _ = p.master.write_all(b"\r");
                            }
                            if let Some(b) = bus.as_mut() {
                                let _ = b.master.write_all(&fwd);
                            }
                        }
                    }
                }
                if let Some(b) = bus.as_mut() {
                    if let Ok(n) = b.master.read(&mut buf) {
                        let mut acks = 0;
                        for &x in &buf[..n] {
                            if let Some(Event::Command(_)) = dec_bus.push(x) {
                                acks += 1;
                            }
                        }
                        for _ in 0..acks {
                            let _ = b.master.write_all(b"\r");
                        }
                    }
                }
                if idle {
                    std::thread::sleep(Duration::from_micros(300));
                }
            }
        });
        Self {
            gw: gwm,
            inject,
            log,
            stop,
            thread: Some(thread),
        }
    }
}

impl Drop for Adapter {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
