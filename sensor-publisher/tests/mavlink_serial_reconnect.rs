//! `--source mavlink:/dev/…` on a serial link that unplugs and comes back: a flight
//! controller on a pseudo-terminal behind a stable device path (as udev's
//! `/dev/serial/by-id/…` link is), whose port vanishes for a second and reappears as a
//! new device. The source reopens the path, counts the reconnect and the lost frames,
//! drops the stale samples the board re-sends, and never publishes a sample out of order.

use std::io::Write;
use std::os::fd::OwnedFd;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use mavlink::dialects::ardupilotmega::{self as apm, MavMessage};
use mavlink::{MavHeader, MavlinkVersion};
use sensor_publisher::sources::{self, Event, Next, SimOptions, SourceSpec};

/// A new pseudo-terminal "plugged in" behind `link`: the master to write to.
fn plug(link: &Path) -> (std::fs::File, OwnedFd) {
    let pty = nix::pty::openpty(None, None).unwrap();
    let name = nix::unistd::ttyname(&pty.slave).unwrap();
    // Raw mode on the slave, as a USB CDC port is.
    let mut t = nix::sys::termios::tcgetattr(&pty.slave).unwrap();
    nix::sys::termios::cfmakeraw(&mut t);
    nix::sys::termios::tcsetattr(&pty.slave, nix::sys::termios::SetArg::TCSANOW, &t).unwrap();
    let _ = std::fs::remove_file(link);
    std::os::unix::fs::symlink(&name, link).unwrap();
    (std::fs::File::from(pty.master), pty.slave)
}

fn imu_frame(seq: u8, t_us: u64) -> Vec<u8> {
    let msg = MavMessage::HIGHRES_IMU(apm::HIGHRES_IMU_DATA {
        time_usec: t_us,
        xacc: 0.1,
        yacc: -0.2,
        zacc: -9.8,
        xgyro: 0.01,
        ygyro: 0.02,
        zgyro: -0.03,
        fields_updated: apm::HighresImuUpdatedFlags::from_bits_truncate(0x3F),
        ..Default::default()
    });
    let hdr = MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: seq,
    };
    let mut v = Vec::new();
    mavlink::write_versioned_msg(&mut v, MavlinkVersion::V2, hdr, &msg).unwrap();
    v
}

#[test]
fn serial_flight_controller_unplugged_and_back() {
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("ttyFC");
    let (mut master, slave) = plug(&link);
    let spec: SourceSpec = format!("mavlink:{}:115200", link.display())
        .parse()
        .unwrap();
    let mut src = sources::open(&spec, &SimOptions::default()).unwrap();
    let done = Arc::new(AtomicBool::new(false));
    let d2 = done.clone();
    let reader = std::thread::spawn(move || {
        let mut imu = Vec::new();
        let t0 = Instant::now();
        while !d2.load(Ordering::Relaxed) && t0.elapsed() < Duration::from_secs(30) {
            if let Next::Event(t) = src.next_event() {
                if let Event::Imu(s) = t.ev {
                    imu.push(s.t_us);
                }
            }
        }
        (imu, src.link_stats().unwrap(), src.detail().unwrap())
    });
    // The board's clock runs in real time from 5 s; a frame every 10 ms.
    let start = Instant::now();
    let board_us = || 5_000_000 + start.elapsed().as_micros() as u64;
    let mut seq = 0u8;
    let mut sent = Vec::new();
    let send = |m: &mut std::fs::File, t: u64, seq: &mut u8| {
        let _ = m.write_all(&imu_frame(*seq, t));
        *seq = seq.wrapping_add(1);
    };
    for _ in 0..100 {
        let t = board_us();
        send(&mut master, t, &mut seq);
        sent.push(t);
        std::thread::sleep(Duration::from_millis(10));
    }
    // Unplugged: the device goes away for 1.2 s; the board runs on.
    drop(master);
    drop(slave);
    std::fs::remove_file(&link).unwrap();
    std::thread::sleep(Duration::from_millis(1200));
    // Back, as a new device behind the same path: the board first re-sends its last
    // five samples from before the cable was pulled, then carries on.
    let (mut master, _slave) = plug(&link);
    std::thread::sleep(Duration::from_millis(700));
    for t in &sent[sent.len() - 5..] {
        send(&mut master, *t, &mut seq);
    }
    for _ in 0..100 {
        send(&mut master, board_us(), &mut seq);
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_millis(500));
    done.store(true, Ordering::Relaxed);
    let (imu, stats, detail) = reader.join().unwrap();
    eprintln!("{} IMU samples; link {stats:?}\n{detail}", imu.len());
    assert!(
        imu.windows(2).all(|w| w[1] > w[0]),
        "IMU time not increasing"
    );
    // The samples before and after; none of the stale ones.
    assert!(
        imu.len() >= 190 && imu.len() <= 200,
        "{} samples",
        imu.len()
    );
    assert!(stats.reconnects >= 1, "{stats:?}");
    // The silence is counted as a gap (frames lost across a reconnect are not attributed
    // to the new connection's sequence numbers).
    assert_eq!(detail["gaps"].as_u64(), Some(1), "{detail}");
    let gap_s = detail["gap_total_s"].as_f64().unwrap_or(0.0);
    assert!((1.7..2.7).contains(&gap_s), "{detail}");
    // Where the clock map has a drift estimate yet, it is the board's true rate (the
    // estimate may still be settling after the gap: then there is none).
    if let Some(drift) = detail["clock"]["drift_ppm"].as_f64() {
        assert!(drift.abs() < 5_000.0, "{detail}");
    }
    assert_eq!(
        detail["samples"]["stale_dropped"].as_u64(),
        Some(5),
        "{detail}"
    );
    // The gap is in the published times: ≈ 1.9 s of board time between the last sample
    // before and the first after.
    let jump = imu.windows(2).map(|w| w[1] - w[0]).max().unwrap_or(0);
    assert!(
        (1_800_000..2_600_000).contains(&jump),
        "largest step {jump} µs"
    );
}
