//! Back ends: where frames go and where received frames come from.
//!
//! - [`CandumpBackend`]: candump log lines to any writer (file, stdout).
//! - [`SlcanBackend`]: a Lawicel serial adapter; bit rate, open, acknowledgement and error
//!   handling, re-open after unplug.
//! - [`SocketCanBackend`]: a Linux SocketCAN interface (`can0`, `vcan0`).

use common::canaerospace::CanFrame;
use common::candump::{self, Timestamp};
use common::slcan::{self, Bitrate, Command, Event};
use std::io::{self, Read, Write};
use std::path::PathBuf;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// A back-end failure. Frames that cannot be sent are dropped and counted.
#[derive(Debug, thiserror::Error)]
pub enum BackendError {
    /// I/O error.
    #[error("{0}")]
    Io(#[from] io::Error),
    /// The adapter is not connected (waiting to re-open).
    #[error("adapter not connected")]
    Disconnected,
    /// The adapter rejected a command with BEL.
    #[error("adapter rejected `{0}`")]
    Rejected(&'static str),
    /// Serial port error.
    #[error("serial port: {0}")]
    Serial(String),
}

/// Counters every back end keeps.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct BackendStats {
    /// Frames written.
    pub sent: u64,
    /// Frames dropped (not connected, write error).
    pub dropped: u64,
    /// Frames received.
    pub received: u64,
    /// Times the device was (re)opened.
    pub opens: u64,
    /// Error replies from the adapter (slcan BEL) or error frames (SocketCAN).
    pub adapter_errors: u64,
    /// Unparseable input from the adapter.
    pub garbage: u64,
    /// Commands the adapter did not acknowledge in time.
    pub ack_timeouts: u64,
}

/// Where frames go.
pub trait Backend: Send {
    /// Short description for logs.
    fn name(&self) -> String;
    /// Send one frame; `now_us` is the gateway clock (used for log time stamps).
    fn send(&mut self, f: &CanFrame, now_us: u64) -> Result<(), BackendError>;
    /// Collect frames received since the last call (never blocks).
    fn recv(&mut self, out: &mut Vec<CanFrame>) -> Result<(), BackendError>;
    /// Flush buffered output.
    fn flush(&mut self) -> Result<(), BackendError> {
        Ok(())
    }
    /// Counters.
    fn stats(&self) -> BackendStats;
    /// True while the device is open (frames are being written, not dropped).
    fn is_up(&self) -> bool {
        true
    }
}

impl BackendStats {
    /// Errors reported by the bus side: adapter error replies or error frames,
    /// unparseable adapter output, unacknowledged commands.
    pub fn bus_errors(&self) -> u64 {
        self.adapter_errors + self.garbage + self.ack_timeouts
    }
}

// ---------------------------------------------------------------------------------------
// candump
// ---------------------------------------------------------------------------------------

/// candump log writer. Time stamps are Unix time: the wall clock at construction plus the
/// gateway clock's progress, so a log of simulated time is consistent too.
pub struct CandumpBackend {
    w: Box<dyn Write + Send>,
    iface: String,
    epoch_us: u64,
    line: String,
    stats: BackendStats,
    unflushed: u64,
    label: String,
}

impl CandumpBackend {
    /// Log to `w` under interface name `iface`; gateway time `start_us` maps to now.
    pub fn new(w: Box<dyn Write + Send>, iface: &str, start_us: u64, label: &str) -> Self {
        let wall = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_micros() as u64);
        Self {
            w,
            iface: iface.into(),
            epoch_us: wall.saturating_sub(start_us),
            line: String::with_capacity(64),
            stats: BackendStats::default(),
            unflushed: 0,
            label: label.into(),
        }
    }
    /// Log to a file (created or truncated), written by a [`BackgroundWriter`] so that a
    /// slow disk never holds up the bus.
    pub fn create(path: &std::path::Path, iface: &str, start_us: u64) -> io::Result<Self> {
        let f = std::fs::File::create(path)?;
        Ok(Self::new(
            Box::new(BackgroundWriter::new(Box::new(f))?),
            iface,
            start_us,
            &format!("candump:{}", path.display()),
        ))
    }
}

/// A writer whose output goes to another thread: `write` collects bytes in memory, `flush`
/// hands them over (never blocking: if the thread is more than [`BackgroundWriter::QUEUE`]
/// flushes behind, the batch is refused with `WouldBlock` and the caller counts it), and
/// the thread writes them to the inner writer. Dropping it writes everything still queued.
///
/// The thread hands each written buffer back, cleared, and `flush` takes one of those as
/// the next buffer: in the steady state a frame costs no heap allocation (test
/// `tests/candump_alloc.rs`).
pub struct BackgroundWriter {
    buf: Vec<u8>,
    tx: Option<std::sync::mpsc::SyncSender<Vec<u8>>>,
    spare: std::sync::mpsc::Receiver<Vec<u8>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl BackgroundWriter {
    /// Batches the writer thread may be behind.
    pub const QUEUE: usize = 4096;
    /// Capacity of a fresh buffer (a flush of the gateway is a few hundred bytes).
    const BUF: usize = 4096;
    /// Buffers made at the start besides the first.
    const SPARES: usize = 8;

    /// Start the writer thread for `inner`.
    pub fn new(mut inner: Box<dyn Write + Send>) -> io::Result<Self> {
        let (tx, rx) = std::sync::mpsc::sync_channel::<Vec<u8>>(Self::QUEUE);
        // Written buffers go back for reuse; if the way back is full, the buffer is freed.
        // A few spares from the start, so a writer thread a few flushes behind costs nothing.
        let (back_tx, spare) = std::sync::mpsc::sync_channel::<Vec<u8>>(Self::QUEUE);
        for _ in 0..Self::SPARES {
            let _ = back_tx.try_send(Vec::with_capacity(Self::BUF));
        }
        let thread = std::thread::Builder::new()
            .name("candump-writer".into())
            .spawn(move || {
                let mut failed = false;
                let mut write = |inner: &mut Box<dyn Write + Send>, mut b: Vec<u8>| {
                    if !failed {
                        if let Err(e) = inner.write_all(&b) {
                            tracing::warn!("candump log: {e}; no further writes");
                            failed = true;
                        }
                    }
                    b.clear();
                    let _ = back_tx.try_send(b);
                };
                while let Ok(b) = rx.recv() {
                    write(&mut inner, b);
                    // Everything queued meanwhile, then one flush to the device.
                    while let Ok(b) = rx.try_recv() {
                        write(&mut inner, b);
                    }
                    let _ = inner.flush();
                }
            })?;
        Ok(Self {
            buf: Vec::with_capacity(Self::BUF),
            tx: Some(tx),
            spare,
            thread: Some(thread),
        })
    }
}

impl Write for BackgroundWriter {
    fn write(&mut self, b: &[u8]) -> io::Result<usize> {
        self.buf.extend_from_slice(b);
        Ok(b.len())
    }
    fn flush(&mut self) -> io::Result<()> {
        if self.buf.is_empty() {
            return Ok(());
        }
        let Some(tx) = self.tx.as_ref() else {
            return Err(io::Error::other("writer closed"));
        };
        match tx.try_send(std::mem::take(&mut self.buf)) {
            Ok(()) => {
                self.buf = self
                    .spare
                    .try_recv()
                    .unwrap_or_else(|_| Vec::with_capacity(Self::BUF));
                Ok(())
            }
            Err(std::sync::mpsc::TrySendError::Full(mut b)) => {
                // Refused: the batch is lost (the caller counts it); keep its buffer.
                b.clear();
                self.buf = b;
                Err(io::ErrorKind::WouldBlock.into())
            }
            Err(std::sync::mpsc::TrySendError::Disconnected(_)) => {
                Err(io::Error::other("writer thread ended"))
            }
        }
    }
}

impl Drop for BackgroundWriter {
    fn drop(&mut self) {
        if !self.buf.is_empty() {
            if let Some(tx) = self.tx.as_ref() {
                let _ = tx.send(std::mem::take(&mut self.buf));
            }
        }
        self.tx = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl CandumpBackend {
    /// Unix time of gateway time 0, µs: log time stamp = this + gateway time.
    pub fn epoch_us(&self) -> u64 {
        self.epoch_us
    }
}

impl Backend for CandumpBackend {
    fn name(&self) -> String {
        self.label.clone()
    }
    fn send(&mut self, f: &CanFrame, now_us: u64) -> Result<(), BackendError> {
        self.line.clear();
        let ts = Timestamp::from_micros(self.epoch_us + now_us);
        // Writing to a String cannot fail.
        let _ = candump::write_line(&mut self.line, ts, &self.iface, f);
        self.line.push('\n');
        match self.w.write_all(self.line.as_bytes()) {
            Ok(()) => {
                self.stats.sent += 1;
                self.unflushed += 1;
                Ok(())
            }
            Err(e) => {
                self.stats.dropped += 1;
                Err(e.into())
            }
        }
    }
    fn recv(&mut self, _out: &mut Vec<CanFrame>) -> Result<(), BackendError> {
        Ok(())
    }
    fn flush(&mut self) -> Result<(), BackendError> {
        match self.w.flush() {
            Ok(()) => {
                self.unflushed = 0;
                Ok(())
            }
            Err(e) => {
                // The lines since the last flush are lost (writer behind or failed).
                self.stats.sent -= self.unflushed;
                self.stats.dropped += self.unflushed;
                self.unflushed = 0;
                Err(e.into())
            }
        }
    }
    fn stats(&self) -> BackendStats {
        self.stats
    }
}

// ---------------------------------------------------------------------------------------
// slcan
// ---------------------------------------------------------------------------------------

/// Options of an slcan adapter.
#[derive(Debug, Clone)]
pub struct SlcanOptions {
    /// Serial device (a stable path such as `/dev/serial/by-id/…` survives re-plugging).
    pub path: PathBuf,
    /// CAN bit rate.
    pub bitrate: Bitrate,
    /// Serial baud rate (ignored by USB CDC adapters).
    pub baud: u32,
    /// How long to wait for a command acknowledgement.
    pub ack_timeout: Duration,
    /// Minimum time between re-open attempts.
    pub reopen_interval: Duration,
    /// Consecutive adapter errors (BEL) after which the channel is closed and re-opened.
    pub max_consecutive_errors: u32,
}

impl SlcanOptions {
    /// Defaults for `path` at `bitrate`.
    pub fn new(path: impl Into<PathBuf>, bitrate: Bitrate) -> Self {
        Self {
            path: path.into(),
            bitrate,
            baud: 115_200,
            ack_timeout: Duration::from_millis(100),
            reopen_interval: Duration::from_millis(500),
            max_consecutive_errors: 50,
        }
    }
}

/// A Lawicel/slcan adapter on a serial port.
pub struct SlcanBackend {
    opt: SlcanOptions,
    port: Option<Box<dyn serialport::SerialPort>>,
    last_attempt: Option<Instant>,
    dec: slcan::Decoder,
    rx: Vec<CanFrame>,
    consecutive_errors: u32,
    stats: BackendStats,
}

impl SlcanBackend {
    /// Create and try to open (failure to open now is not an error: it retries).
    pub fn new(opt: SlcanOptions) -> Self {
        let mut s = Self {
            opt,
            port: None,
            last_attempt: None,
            dec: slcan::Decoder::new(),
            rx: Vec::new(),
            consecutive_errors: 0,
            stats: BackendStats::default(),
        };
        if let Err(e) = s.open() {
            tracing::warn!(path = %s.opt.path.display(), "slcan: {e}; will retry");
        }
        s
    }

    /// True if the port is open.
    pub fn is_connected(&self) -> bool {
        self.port.is_some()
    }

    fn command(&mut self, c: Command, what: &'static str) -> Result<(), BackendError> {
        let mut buf = [0u8; slcan::MAX_LINE];
        let n = slcan::encode_command(&c, &mut buf);
        let port = self.port.as_mut().ok_or(BackendError::Disconnected)?;
        port.write_all(&buf[..n])?;
        port.flush()?;
        let deadline = Instant::now() + self.opt.ack_timeout;
        let mut b = [0u8; 64];
        while Instant::now() < deadline {
            let port = self.port.as_mut().ok_or(BackendError::Disconnected)?;
            match port.read(&mut b) {
                Ok(0) => {}
                Ok(k) => {
                    let mut res = None;
                    for &x in &b[..k] {
                        match self.dec.push(x) {
                            Some(Event::Ack) if res.is_none() => res = Some(Ok(())),
                            Some(Event::Error) if res.is_none() => {
                                self.stats.adapter_errors += 1;
                                res = Some(Err(BackendError::Rejected(what)))
                            }
                            Some(Event::Frame { frame, .. }) => {
                                self.stats.received += 1;
                                self.rx.push(frame)
                            }
                            Some(Event::Invalid(_)) => self.stats.garbage += 1,
                            _ => {}
                        }
                    }
                    if let Some(r) = res {
                        return r;
                    }
                }
                Err(e) if e.kind() == io::ErrorKind::TimedOut => {}
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e.into()),
            }
        }
        self.stats.ack_timeouts += 1;
        tracing::warn!("slcan: no acknowledgement of `{what}`");
        Ok(())
    }

    /// Open the port and the CAN channel: `C` (close a channel left open, answer
    /// ignored), `Sn`, `O`. A BEL reply to `Sn` or `O` fails the open.
    pub fn open(&mut self) -> Result<(), BackendError> {
        self.last_attempt = Some(Instant::now());
        self.port = None;
        let port = serialport::new(self.opt.path.to_string_lossy(), self.opt.baud)
            .timeout(Duration::from_millis(5))
            .open()
            .map_err(|e| BackendError::Serial(e.to_string()))?;
        self.port = Some(port);
        self.dec = slcan::Decoder::new();
        let r = (|| {
            let _ = self.command(Command::Close, "C");
            self.command(Command::Bitrate(self.opt.bitrate), "S")?;
            self.command(Command::Open, "O")
        })();
        match r {
            Ok(()) => {
                self.stats.opens += 1;
                self.consecutive_errors = 0;
                tracing::info!(path = %self.opt.path.display(), bitrate = self.opt.bitrate.bps(), "slcan open");
                Ok(())
            }
            Err(e) => {
                self.port = None;
                Err(e)
            }
        }
    }

    fn lost(&mut self, e: &io::Error) {
        tracing::warn!(path = %self.opt.path.display(), "slcan adapter lost: {e}");
        self.port = None;
    }

    fn ensure_open(&mut self) -> Result<(), BackendError> {
        if self.port.is_some() {
            return Ok(());
        }
        if self
            .last_attempt
            .is_some_and(|t| t.elapsed() < self.opt.reopen_interval)
        {
            return Err(BackendError::Disconnected);
        }
        self.open()
    }

    fn pump(&mut self) {
        let mut b = [0u8; 256];
        loop {
            let Some(port) = self.port.as_mut() else {
                return;
            };
            match port.bytes_to_read() {
                Ok(0) => return,
                Ok(_) => {}
                Err(e) => {
                    let e = io::Error::other(e.to_string());
                    self.lost(&e);
                    return;
                }
            }
            match port.read(&mut b) {
                Ok(0) => return,
                Ok(k) => {
                    for &x in &b[..k] {
                        match self.dec.push(x) {
                            Some(Event::Frame { frame, .. }) => {
                                self.stats.received += 1;
                                self.rx.push(frame);
                            }
                            Some(Event::Error) => {
                                self.stats.adapter_errors += 1;
                                self.consecutive_errors += 1;
                            }
                            Some(Event::TxAck) | Some(Event::Ack) => self.consecutive_errors = 0,
                            Some(Event::Invalid(_)) => self.stats.garbage += 1,
                            _ => {}
                        }
                    }
                }
                Err(e) if e.kind() == io::ErrorKind::TimedOut => return,
                Err(e) => {
                    self.lost(&e);
                    return;
                }
            }
        }
    }
}

impl Backend for SlcanBackend {
    fn name(&self) -> String {
        format!("slcan:{}", self.opt.path.display())
    }
    fn send(&mut self, f: &CanFrame, _now_us: u64) -> Result<(), BackendError> {
        if let Err(e) = self.ensure_open() {
            self.stats.dropped += 1;
            return Err(e);
        }
        if self.consecutive_errors >= self.opt.max_consecutive_errors {
            tracing::warn!(
                "slcan: {} consecutive adapter errors, re-opening",
                self.consecutive_errors
            );
            self.consecutive_errors = 0;
            if let Err(e) = self.open() {
                self.stats.dropped += 1;
                return Err(e);
            }
        }
        let mut buf = [0u8; slcan::MAX_LINE];
        let n = slcan::encode_frame(f, &mut buf);
        let Some(port) = self.port.as_mut() else {
            self.stats.dropped += 1;
            return Err(BackendError::Disconnected);
        };
        match port.write_all(&buf[..n]) {
            Ok(()) => {
                self.stats.sent += 1;
                Ok(())
            }
            Err(e) => {
                self.stats.dropped += 1;
                self.lost(&e);
                Err(e.into())
            }
        }
    }
    fn recv(&mut self, out: &mut Vec<CanFrame>) -> Result<(), BackendError> {
        self.pump();
        out.append(&mut self.rx);
        Ok(())
    }
    fn flush(&mut self) -> Result<(), BackendError> {
        if let Some(p) = self.port.as_mut() {
            if let Err(e) = p.flush() {
                self.lost(&e);
                return Err(e.into());
            }
        }
        Ok(())
    }
    fn stats(&self) -> BackendStats {
        self.stats
    }
    fn is_up(&self) -> bool {
        self.port.is_some()
    }
}

// ---------------------------------------------------------------------------------------
// SocketCAN
// ---------------------------------------------------------------------------------------

/// Convert to a socketcan frame.
pub fn to_socketcan(f: &CanFrame) -> Option<socketcan::CanFrame> {
    use socketcan::{EmbeddedFrame, ExtendedId, Id, StandardId};
    let id: Id = if f.extended {
        Id::Extended(ExtendedId::new(f.id)?)
    } else {
        Id::Standard(StandardId::new(u16::try_from(f.id).ok()?)?)
    };
    if f.rtr {
        socketcan::CanFrame::new_remote(id, f.dlc as usize)
    } else {
        socketcan::CanFrame::new(id, f.payload())
    }
}

/// Convert from a socketcan frame (`None` for error frames).
pub fn from_socketcan(f: &socketcan::CanFrame) -> Option<CanFrame> {
    use socketcan::{EmbeddedFrame, Id};
    if matches!(f, socketcan::CanFrame::Error(_)) {
        return None;
    }
    let (id, ext) = match f.id() {
        Id::Standard(s) => (s.as_raw() as u32, false),
        Id::Extended(e) => (e.as_raw(), true),
    };
    if f.is_remote_frame() {
        CanFrame::remote(id, ext, f.dlc() as u8).ok()
    } else {
        CanFrame::new(id, ext, f.data()).ok()
    }
}

/// A SocketCAN interface. The bit rate is a property of the interface
/// (`ip link set can0 type can bitrate 1000000`), not set here.
pub struct SocketCanBackend {
    iface: String,
    sock: Option<socketcan::CanSocket>,
    last_attempt: Option<Instant>,
    stats: BackendStats,
}

impl SocketCanBackend {
    /// Open `iface` (non-blocking). Failure to open now is retried every 500 ms.
    pub fn new(iface: &str) -> Self {
        let mut s = Self {
            iface: iface.into(),
            sock: None,
            last_attempt: None,
            stats: BackendStats::default(),
        };
        if let Err(e) = s.open() {
            tracing::warn!(iface, "SocketCAN: {e}; will retry");
        }
        s
    }
    fn open(&mut self) -> Result<(), BackendError> {
        use socketcan::Socket;
        self.last_attempt = Some(Instant::now());
        let s = socketcan::CanSocket::open(&self.iface)?;
        s.set_nonblocking(true)?;
        // Error frames (bus-off, error passive, lost arbitration…) are counted as bus
        // errors; a kernel without error reporting just leaves the count at 0.
        let _ = socketcan::SocketOptions::set_error_filter_accept_all(&s);
        self.sock = Some(s);
        self.stats.opens += 1;
        Ok(())
    }
}

impl Backend for SocketCanBackend {
    fn name(&self) -> String {
        format!("socketcan:{}", self.iface)
    }
    fn send(&mut self, f: &CanFrame, _now_us: u64) -> Result<(), BackendError> {
        use socketcan::Socket;
        if self.sock.is_none() {
            if self
                .last_attempt
                .is_some_and(|t| t.elapsed() < Duration::from_millis(500))
            {
                self.stats.dropped += 1;
                return Err(BackendError::Disconnected);
            }
            if let Err(e) = self.open() {
                self.stats.dropped += 1;
                return Err(e);
            }
        }
        let (Some(s), Some(frame)) = (self.sock.as_ref(), to_socketcan(f)) else {
            self.stats.dropped += 1;
            return Err(BackendError::Disconnected);
        };
        match s.write_frame(&frame) {
            Ok(()) => {
                self.stats.sent += 1;
                Ok(())
            }
            Err(e) => {
                self.stats.dropped += 1;
                if e.kind() != io::ErrorKind::WouldBlock {
                    self.sock = None;
                }
                Err(e.into())
            }
        }
    }
    fn recv(&mut self, out: &mut Vec<CanFrame>) -> Result<(), BackendError> {
        use socketcan::Socket;
        let Some(s) = self.sock.as_ref() else {
            return Ok(());
        };
        loop {
            match s.read_frame() {
                Ok(f) => match from_socketcan(&f) {
                    Some(f) => {
                        self.stats.received += 1;
                        out.push(f);
                    }
                    None => self.stats.adapter_errors += 1,
                },
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => return Ok(()),
                Err(e) => {
                    self.sock = None;
                    return Err(e.into());
                }
            }
        }
    }
    fn stats(&self) -> BackendStats {
        self.stats
    }
    fn is_up(&self) -> bool {
        self.sock.is_some()
    }
}

/// Frames collected in memory (tests, benchmarks).
#[derive(Default)]
pub struct MemoryBackend {
    /// Frames sent with their gateway time.
    pub sent: Vec<(u64, CanFrame)>,
    /// Frames to hand to the gateway on the next `recv`.
    pub inbox: Vec<CanFrame>,
    stats: BackendStats,
}

impl Backend for MemoryBackend {
    fn name(&self) -> String {
        "memory".into()
    }
    fn send(&mut self, f: &CanFrame, now_us: u64) -> Result<(), BackendError> {
        self.sent.push((now_us, *f));
        self.stats.sent += 1;
        Ok(())
    }
    fn recv(&mut self, out: &mut Vec<CanFrame>) -> Result<(), BackendError> {
        self.stats.received += self.inbox.len() as u64;
        out.append(&mut self.inbox);
        Ok(())
    }
    fn stats(&self) -> BackendStats {
        self.stats
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn socketcan_conversion_round_trip() {
        for f in [
            CanFrame::new(0x137, false, &[1, 2, 0, 7, 0x3F, 0xC0, 0, 0]).unwrap(),
            CanFrame::new(0x10130, true, &[1, 2, 3]).unwrap(),
            CanFrame::remote(0x80, false, 4).unwrap(),
        ] {
            let s = to_socketcan(&f).unwrap();
            assert_eq!(from_socketcan(&s).unwrap(), f);
        }
        assert!(to_socketcan(&CanFrame {
            id: 0x800,
            extended: false,
            rtr: false,
            dlc: 0,
            data: [0; 8]
        })
        .is_none());
    }

    #[test]
    fn socketcan_missing_interface_is_not_fatal() {
        let mut b = SocketCanBackend::new("uavnav-nonexistent0");
        let f = CanFrame::new(0x137, false, &[0; 8]).unwrap();
        assert!(b.send(&f, 0).is_err());
        assert_eq!(b.stats().dropped, 1);
        let mut v = Vec::new();
        assert!(b.recv(&mut v).is_ok());
    }

    #[test]
    fn candump_file_through_the_writer_thread() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("x.log");
        let mut b = CandumpBackend::create(&path, "can0", 0).unwrap();
        for k in 0..1000u64 {
            b.send(&CanFrame::new(0x137, false, &[1, 2]).unwrap(), k * 100)
                .unwrap();
            if k % 10 == 9 {
                b.flush().unwrap();
            }
        }
        b.send(&CanFrame::new(0x138, false, &[3]).unwrap(), 200_000)
            .unwrap();
        assert_eq!(b.stats().sent, 1001);
        drop(b);
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<_> = text.lines().collect();
        assert_eq!(lines.len(), 1001, "the unflushed tail is written on drop");
        assert!(lines[1000].ends_with("138#03"), "{}", lines[1000]);
    }

    #[test]
    fn candump_lines() {
        use std::sync::{Arc, Mutex};
        #[derive(Clone, Default)]
        struct Shared(Arc<Mutex<Vec<u8>>>);
        impl Write for Shared {
            fn write(&mut self, b: &[u8]) -> io::Result<usize> {
                self.0.lock().unwrap().extend_from_slice(b);
                Ok(b.len())
            }
            fn flush(&mut self) -> io::Result<()> {
                Ok(())
            }
        }
        let sh = Shared::default();
        let mut b = CandumpBackend::new(Box::new(sh.clone()), "can0", 0, "mem");
        b.send(&CanFrame::new(0x137, false, &[1, 2]).unwrap(), 0)
            .unwrap();
        b.send(&CanFrame::new(0x137, false, &[1, 3]).unwrap(), 12_500)
            .unwrap();
        let text = String::from_utf8(sh.0.lock().unwrap().clone()).unwrap();
        let lines: Vec<_> = text
            .lines()
            .map(|l| candump::parse_line(l).unwrap())
            .collect();
        assert_eq!(lines.len(), 2);
        assert_eq!(lines[1].ts.as_micros() - lines[0].ts.as_micros(), 12_500);
        assert_eq!(lines[1].frame.payload(), &[1, 3]);
    }
}
