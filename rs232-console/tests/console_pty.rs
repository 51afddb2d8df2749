//! The console over a real pseudo-terminal: typed commands, answers, and the adapter
//! being unplugged (the pty closed and its device path gone) and plugged back.

mod support;

use std::io::{Read, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use rs232_console::port::{run, PortConfig};
use rs232_console::session::{Session, SessionConfig};
use support::FakeUnit;

struct Pty {
    master: std::fs::File,
    _slave: std::os::fd::OwnedFd,
    path: String,
}

fn pty() -> Pty {
    let r = nix::pty::openpty(None, None).expect("openpty");
    let path = nix::unistd::ttyname(&r.slave)
        .unwrap()
        .to_string_lossy()
        .to_string();
    // Raw mode on the slave so the line discipline passes bytes unchanged.
    let mut t = nix::sys::termios::tcgetattr(&r.slave).unwrap();
    nix::sys::termios::cfmakeraw(&mut t);
    nix::sys::termios::tcsetattr(&r.slave, nix::sys::termios::SetArg::TCSANOW, &t).unwrap();
    let fl = nix::fcntl::fcntl(&r.master, nix::fcntl::FcntlArg::F_GETFL).unwrap();
    let fl = nix::fcntl::OFlag::from_bits_truncate(fl) | nix::fcntl::OFlag::O_NONBLOCK;
    nix::fcntl::fcntl(&r.master, nix::fcntl::FcntlArg::F_SETFL(fl)).unwrap();
    Pty {
        master: std::fs::File::from(r.master),
        _slave: r.slave,
        path,
    }
}

fn read_until(m: &mut std::fs::File, needle: &str, timeout: Duration) -> String {
    let t0 = Instant::now();
    let mut acc = String::new();
    let mut buf = [0u8; 4096];
    while t0.elapsed() < timeout {
        match m.read(&mut buf) {
            Ok(n) if n > 0 => {
                acc += &String::from_utf8_lossy(&buf[..n]);
                if acc.contains(needle) {
                    return acc;
                }
            }
            _ => std::thread::sleep(Duration::from_millis(5)),
        }
    }
    panic!("timed out waiting for {needle:?}; got {acc:?}");
}

#[test]
fn commands_over_a_pty_and_replug() {
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("ttyUAV");
    let mut p1 = pty();
    std::os::unix::fs::symlink(&p1.path, &link).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let cfg = PortConfig {
        reopen_interval: Duration::from_millis(50),
        ..PortConfig::new(link.to_str().unwrap())
    };
    let st = stop.clone();
    let lines_out = cfg.lines_out.clone();
    let h = std::thread::spawn(move || {
        let mut u = FakeUnit::new();
        let mut s = Session::new(SessionConfig::default(), Instant::now());
        run(&cfg, &mut s, &mut u, &st)
    });
    read_until(&mut p1.master, "type `help`", Duration::from_secs(10));
    p1.master.write_all(b"status\r\n").unwrap();
    read_until(&mut p1.master, "selected: eskf-a", Duration::from_secs(5));
    p1.master
        .write_all(&[0xde, 0xad, 0xbe, 0xef, b'\n'])
        .unwrap();
    read_until(&mut p1.master, "non-text input", Duration::from_secs(5));
    p1.master.write_all(b"nmea on 5\r").unwrap();
    let out = read_until(&mut p1.master, "$PUAVATT", Duration::from_secs(5));
    assert!(out.contains("$GNGGA"), "{out}");
    // The heartbeat's msgs_out counts what went out: at least the banner, two replies
    // and the NMEA sentences read so far (it read 0 while 549 sentences went out).
    let n = lines_out.load(Ordering::Relaxed);
    assert!(
        n >= 3 + out.matches('$').count() as u64,
        "{n} lines counted"
    );
    // Sentences only in NMEA mode: the banner comes back once it is off.
    p1.master.write_all(b"nmea off\r").unwrap();
    read_until(&mut p1.master, "NMEA output off", Duration::from_secs(5));
    // Unplug: the device disappears.
    drop(p1);
    std::fs::remove_file(&link).unwrap();
    std::thread::sleep(Duration::from_millis(300));
    // Plug back in (a new device at the same path): the console comes back by itself.
    let mut p2 = pty();
    std::os::unix::fs::symlink(&p2.path, &link).unwrap();
    read_until(&mut p2.master, "type `help`", Duration::from_secs(10));
    p2.master.write_all(b"version\r").unwrap();
    read_until(&mut p2.master, "schema 1", Duration::from_secs(5));
    stop.store(true, Ordering::Relaxed);
    let stats = h.join().unwrap();
    assert!(stats.opens >= 2, "{stats:?}");
    assert!(stats.disconnects >= 1, "{stats:?}");
}

#[test]
fn a_pty_nobody_reads_drops_output_but_stays_open() {
    let mut p = pty();
    let stop = Arc::new(AtomicBool::new(false));
    let cfg = PortConfig::new(&p.path);
    let st = stop.clone();
    let h = std::thread::spawn(move || {
        let t0 = Instant::now();
        let mut u = FakeUnit::new();
        let mut s = Session::new(SessionConfig::default(), t0);
        assert!(s.input(b"nmea on 19\r", &mut u, t0)[0].contains("NMEA output at 19 Hz"));
        run(&cfg, &mut s, &mut u, &st)
    });
    // Nobody reads for 4 s: the pseudo-terminal's buffer fills and stays full.
    std::thread::sleep(Duration::from_secs(4));
    // Then a reader comes: NMEA flows again on the same open port.
    let mut buf = vec![0u8; 1 << 16];
    let t0 = Instant::now();
    let mut drained = 0;
    while t0.elapsed() < Duration::from_millis(500) {
        match p.master.read(&mut buf) {
            Ok(n) if n > 0 => drained += n,
            _ => std::thread::sleep(Duration::from_millis(5)),
        }
    }
    assert!(drained > 0);
    let out = read_until(&mut p.master, "GGA,", Duration::from_secs(5));
    assert!(!out.contains("type `help`"), "no banner in NMEA mode");
    stop.store(true, Ordering::Relaxed);
    let stats = h.join().unwrap();
    assert_eq!(stats.disconnects, 0, "{stats:?}");
    assert_eq!(stats.opens, 1, "{stats:?}");
    assert!(stats.dropped_lines > 0, "{stats:?}");
}
