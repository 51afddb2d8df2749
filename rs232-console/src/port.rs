//! The serial-port loop: open the port (8N1 at the configured baud rate), feed the
//! session, write its replies, and when the adapter disappears keep trying to reopen it
//! — the console never exits because of the port.
//!
//! Output nobody reads (a pseudo-terminal without a reader, a stopped terminal) fills
//! the port's buffer; writes then time out and the rest of that output is dropped and
//! counted, the port stays open. A port that keeps failing is reopened with a growing
//! delay (up to [`PortConfig::max_reopen_interval`]) and logged once per outage, not at
//! every attempt.

use std::io::ErrorKind;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::session::Session;
use crate::unit::Unit;

/// Port settings.
#[derive(Debug, Clone)]
pub struct PortConfig {
    /// Device path, e.g. `/dev/ttyUSB0`.
    pub path: String,
    /// Baud rate (8N1, no flow control).
    pub baud: u32,
    /// Delay before the first reopen attempt; it doubles while the port keeps failing.
    pub reopen_interval: Duration,
    /// Longest delay between reopen attempts.
    pub max_reopen_interval: Duration,
    /// Read timeout, which is also the tick period of periodic output.
    pub poll: Duration,
    /// Lines written to the port (sentences, replies, JSON lines), shared with the
    /// heartbeat's `msgs_out`.
    pub lines_out: Arc<AtomicU64>,
}

impl PortConfig {
    /// Defaults for `path` at 115200 baud.
    pub fn new(path: &str) -> Self {
        Self {
            path: path.into(),
            baud: 115_200,
            reopen_interval: Duration::from_millis(500),
            max_reopen_interval: Duration::from_secs(5),
            poll: Duration::from_millis(5),
            lines_out: Arc::default(),
        }
    }
}

/// Counters of the port loop.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PortStats {
    /// Successful opens.
    pub opens: u64,
    /// Bytes read.
    pub bytes_in: u64,
    /// Bytes written.
    pub bytes_out: u64,
    /// Times the port failed and was closed.
    pub disconnects: u64,
    /// Output lines dropped because the port did not take them in time (no reader).
    pub dropped_lines: u64,
}

/// A session that lasted this long (or read input) counts as a working port: the next
/// failure is a new outage, logged again.
const HEALTHY_SESSION: Duration = Duration::from_secs(5);

fn open(cfg: &PortConfig) -> Result<Box<dyn serialport::SerialPort>, serialport::Error> {
    serialport::new(&cfg.path, cfg.baud)
        .data_bits(serialport::DataBits::Eight)
        .parity(serialport::Parity::None)
        .stop_bits(serialport::StopBits::One)
        .flow_control(serialport::FlowControl::None)
        .timeout(cfg.poll)
        .open()
}

/// Run the console on the port until `stop` is set. Returns the loop counters.
pub fn run(
    cfg: &PortConfig,
    session: &mut Session,
    unit: &mut dyn Unit,
    stop: &AtomicBool,
) -> PortStats {
    let mut stats = PortStats::default();
    let mut logged_open_error = false;
    // In an outage: failures so far (the reopen delay doubles with each).
    let mut failures = 0u32;
    let mut outage_logged = false;
    while !stop.load(Ordering::Relaxed) {
        let backoff = cfg
            .reopen_interval
            .saturating_mul(1 << failures.min(16))
            .min(cfg.max_reopen_interval);
        let mut port = match open(cfg) {
            Ok(p) => {
                stats.opens += 1;
                logged_open_error = false;
                if outage_logged {
                    tracing::debug!(port = %cfg.path, baud = cfg.baud, "service port reopened");
                } else {
                    tracing::info!(port = %cfg.path, baud = cfg.baud, "service port open");
                }
                p
            }
            Err(e) => {
                if !logged_open_error {
                    tracing::warn!(port = %cfg.path, error = %e, "cannot open service port; retrying");
                    logged_open_error = true;
                }
                failures = failures.saturating_add(1);
                sleep_unless_stopped(backoff, stop);
                continue;
            }
        };
        let t_open = Instant::now();
        let bytes_in = stats.bytes_in;
        let ok = serve(cfg, &mut *port, session, unit, stop, &mut stats);
        if t_open.elapsed() >= HEALTHY_SESSION || stats.bytes_in > bytes_in {
            failures = 0;
            outage_logged = false;
        }
        if !ok {
            stats.disconnects += 1;
            if outage_logged {
                tracing::debug!(port = %cfg.path, failures, "service port still failing");
            } else {
                tracing::warn!(port = %cfg.path, "service port lost; reopening (further failures of this outage are logged at debug level)");
                outage_logged = true;
            }
            drop(port);
            failures = failures.saturating_add(1);
            let backoff = cfg
                .reopen_interval
                .saturating_mul(1 << (failures - 1).min(16))
                .min(cfg.max_reopen_interval);
            sleep_unless_stopped(backoff, stop);
        }
    }
    stats
}

fn sleep_unless_stopped(d: Duration, stop: &AtomicBool) {
    let t0 = Instant::now();
    while t0.elapsed() < d && !stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(20).min(d));
    }
}

/// What writing a batch of lines did.
enum Written {
    All,
    /// The port took nothing more in time: the rest was dropped.
    Dropped,
    /// The port failed.
    Failed,
}

fn write_lines(
    port: &mut dyn serialport::SerialPort,
    lines: &[String],
    stats: &mut PortStats,
    lines_out: &AtomicU64,
) -> Written {
    for (i, l) in lines.iter().enumerate() {
        let mut b = l.as_bytes();
        while !b.is_empty() {
            match port.write(b) {
                Ok(0) => return Written::Failed,
                Ok(n) => {
                    stats.bytes_out += n as u64;
                    b = &b[n..];
                    if b.is_empty() {
                        lines_out.fetch_add(1, Ordering::Relaxed);
                    }
                }
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) if e.kind() == ErrorKind::TimedOut || e.kind() == ErrorKind::WouldBlock => {
                    // Nobody reads: drop the rest of this output (a half-written line is
                    // finished by the next CR LF; NMEA listeners discard it by checksum).
                    stats.dropped_lines += (lines.len() - i) as u64;
                    return Written::Dropped;
                }
                Err(e) => {
                    tracing::debug!(error = %e, "write failed");
                    return Written::Failed;
                }
            }
        }
    }
    Written::All
}

/// Write `lines`; log once when output starts being dropped and when it flows again.
/// False when the port failed.
fn write_reporting(
    port: &mut dyn serialport::SerialPort,
    lines: &[String],
    stats: &mut PortStats,
    dropping: &mut bool,
    lines_out: &AtomicU64,
) -> bool {
    match write_lines(port, lines, stats, lines_out) {
        Written::All => {
            if *dropping && !lines.is_empty() {
                tracing::info!("service port output flows again");
                *dropping = false;
            }
            true
        }
        Written::Dropped => {
            if !*dropping {
                tracing::warn!(
                    dropped = stats.dropped_lines,
                    "service port does not take output (no reader?): dropping it until it does"
                );
                *dropping = true;
            }
            true
        }
        Written::Failed => false,
    }
}

/// Serve one open port; false when it failed.
fn serve(
    cfg: &PortConfig,
    port: &mut dyn serialport::SerialPort,
    session: &mut Session,
    unit: &mut dyn Unit,
    stop: &AtomicBool,
    stats: &mut PortStats,
) -> bool {
    if matches!(
        write_lines(port, &session.banner(), stats, &cfg.lines_out),
        Written::Failed
    ) {
        return false;
    }
    let mut buf = [0u8; 512];
    let mut zero_reads = 0u32;
    let mut dropping = false;
    while !stop.load(Ordering::Relaxed) {
        match port.read(&mut buf) {
            Ok(0) => {
                // A closed pseudo-terminal or vanished device reads 0 repeatedly.
                zero_reads += 1;
                if zero_reads > 20 {
                    return false;
                }
                std::thread::sleep(Duration::from_millis(5));
            }
            Ok(n) => {
                zero_reads = 0;
                stats.bytes_in += n as u64;
                let out = session.input(&buf[..n], unit, Instant::now());
                if !write_reporting(port, &out, stats, &mut dropping, &cfg.lines_out) {
                    return false;
                }
            }
            Err(e) if e.kind() == ErrorKind::TimedOut || e.kind() == ErrorKind::Interrupted => {}
            Err(e) => {
                tracing::debug!(error = %e, "read failed");
                return false;
            }
        }
        let out = session.tick(unit, Instant::now());
        if !write_reporting(port, &out, stats, &mut dropping, &cfg.lines_out) {
            return false;
        }
    }
    true
}
