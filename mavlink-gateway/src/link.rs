//! Output links: serial port, UDP (to a fixed address, or to whoever last sent to our
//! port) and TCP (client, reconnecting). Every frame is MAVLink 2, numbered per link.
//! A link that is down drops frames (counted) and is re-opened every 500 ms.

use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs, UdpSocket};
use std::time::{Duration, Instant};

use mavlink::dialects::ardupilotmega::MavMessage;
use serde::Serialize;

use crate::gateway::Role;

/// Re-open interval of a link that is down.
pub const RETRY: Duration = Duration::from_millis(500);

/// A link spec that cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("bad link `{spec}`: {reason} (expected PORT[:BAUD], udp:BIND:PORT, udpout:HOST:PORT or tcp:HOST:PORT)")]
pub struct SpecError {
    /// The spec.
    pub spec: String,
    /// Why.
    pub reason: &'static str,
}

/// Where a link goes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Endpoint {
    /// Serial port.
    Serial {
        /// Device.
        path: String,
        /// Baud rate.
        baud: u32,
    },
    /// Listen on `HOST:PORT`, send to the last sender.
    UdpIn(String),
    /// Send to `HOST:PORT`.
    UdpOut(String),
    /// TCP client to `HOST:PORT`.
    Tcp(String),
}

impl std::str::FromStr for Endpoint {
    type Err = SpecError;
    fn from_str(s: &str) -> Result<Self, SpecError> {
        let bad = |reason| SpecError {
            spec: s.into(),
            reason,
        };
        let hp = |r: &str| -> Result<String, SpecError> {
            let (h, p) = r
                .rsplit_once(':')
                .ok_or_else(|| bad("expected HOST:PORT"))?;
            if h.is_empty() {
                return Err(bad("empty host"));
            }
            p.parse::<u16>().map_err(|_| bad("bad port"))?;
            Ok(r.into())
        };
        if let Some(r) = s.strip_prefix("udp:").or_else(|| s.strip_prefix("udpin:")) {
            return Ok(Self::UdpIn(hp(r)?));
        }
        if let Some(r) = s.strip_prefix("udpout:") {
            return Ok(Self::UdpOut(hp(r)?));
        }
        if let Some(r) = s.strip_prefix("tcp:") {
            return Ok(Self::Tcp(hp(r)?));
        }
        let (path, baud) = match s.rsplit_once('@').or_else(|| {
            s.rsplit_once(':')
                .filter(|(_, b)| !b.is_empty() && b.bytes().all(|c| c.is_ascii_digit()))
        }) {
            Some((p, b)) => (p, b.parse().map_err(|_| bad("bad baud rate"))?),
            None => (s, 57_600),
        };
        if path.is_empty() {
            return Err(bad("empty port"));
        }
        Ok(Self::Serial {
            path: path.into(),
            baud,
        })
    }
}

impl std::fmt::Display for Endpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Serial { path, baud } => write!(f, "{path}:{baud}"),
            Self::UdpIn(a) => write!(f, "udp:{a}"),
            Self::UdpOut(a) => write!(f, "udpout:{a}"),
            Self::Tcp(a) => write!(f, "tcp:{a}"),
        }
    }
}

enum Conn {
    Serial(Box<dyn serialport::SerialPort>),
    Tcp(TcpStream),
    Udp {
        sock: UdpSocket,
        peer: Option<SocketAddr>,
    },
}

/// Counters of a link.
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq, Eq)]
pub struct LinkCounters {
    /// Frames written.
    pub sent: u64,
    /// Frames dropped (link down, no UDP peer yet, write error).
    pub dropped: u64,
    /// Bytes received (and ignored) from the other end.
    pub received: u64,
    /// Successful opens.
    pub opens: u32,
}

/// An output link with its role.
pub struct Link {
    /// Which messages go here.
    pub role: Role,
    ep: Endpoint,
    conn: Option<Conn>,
    seq: u8,
    last_try: Option<Instant>,
    last_error: Option<String>,
    /// Counters.
    pub counters: LinkCounters,
}

impl Link {
    /// A link (opened on first use).
    pub fn new(role: Role, ep: Endpoint) -> Self {
        Self {
            role,
            ep,
            conn: None,
            seq: 0,
            last_try: None,
            last_error: None,
            counters: LinkCounters::default(),
        }
    }

    /// `gcs:udpout:…` style name.
    pub fn name(&self) -> String {
        let r = match self.role {
            Role::Gcs => "gcs",
            Role::Autopilot => "autopilot",
            Role::All => "all",
        };
        format!("{r}:{}", self.ep)
    }

    /// Open (and able to send).
    pub fn is_up(&self) -> bool {
        match &self.conn {
            None => false,
            Some(Conn::Udp { peer, .. }) => peer.is_some(),
            Some(_) => true,
        }
    }

    fn open(&self) -> std::io::Result<Conn> {
        let resolve = |a: &str| {
            a.to_socket_addrs()?
                .next()
                .ok_or_else(|| std::io::Error::new(ErrorKind::NotFound, "no address"))
        };
        Ok(match &self.ep {
            Endpoint::Serial { path, baud } => Conn::Serial(
                serialport::new(path, *baud)
                    .timeout(Duration::from_millis(20))
                    .open()
                    .map_err(std::io::Error::other)?,
            ),
            Endpoint::Tcp(a) => {
                let s = TcpStream::connect_timeout(&resolve(a)?, Duration::from_millis(500))?;
                s.set_nodelay(true)?;
                s.set_nonblocking(true)?;
                Conn::Tcp(s)
            }
            Endpoint::UdpIn(a) => {
                let sock = UdpSocket::bind(resolve(a)?)?;
                sock.set_nonblocking(true)?;
                Conn::Udp { sock, peer: None }
            }
            Endpoint::UdpOut(a) => {
                let peer = resolve(a)?;
                let sock = UdpSocket::bind(if peer.is_ipv4() {
                    "0.0.0.0:0"
                } else {
                    "[::]:0"
                })?;
                sock.set_nonblocking(true)?;
                Conn::Udp {
                    sock,
                    peer: Some(peer),
                }
            }
        })
    }

    /// Open the link if it is down and the retry interval has passed; read and discard
    /// what the other end sent (learning a UDP peer).
    pub fn service(&mut self) {
        if self.conn.is_none() {
            if self.last_try.is_some_and(|t| t.elapsed() < RETRY) {
                return;
            }
            self.last_try = Some(Instant::now());
            match self.open() {
                Ok(c) => {
                    self.counters.opens += 1;
                    self.last_error = None;
                    tracing::info!(link = %self.name(), "link open");
                    self.conn = Some(c);
                }
                Err(e) => {
                    let m = e.to_string();
                    if self.last_error.as_deref() != Some(&m) {
                        tracing::warn!(link = %self.name(), "cannot open: {m} (retrying every {RETRY:?})");
                        self.last_error = Some(m);
                    }
                    return;
                }
            }
        }
        let mut buf = [0u8; 2048];
        let mut failed = false;
        match self.conn.as_mut() {
            Some(Conn::Udp { sock, peer }) => {
                while let Ok((n, from)) = sock.recv_from(&mut buf) {
                    self.counters.received += n as u64;
                    if matches!(self.ep, Endpoint::UdpIn(_)) {
                        *peer = Some(from);
                    }
                }
            }
            Some(Conn::Tcp(s)) => loop {
                match s.read(&mut buf) {
                    Ok(0) => {
                        failed = true;
                        break;
                    }
                    Ok(n) => self.counters.received += n as u64,
                    Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                    Err(_) => {
                        failed = true;
                        break;
                    }
                }
            },
            Some(Conn::Serial(p)) => {
                if let Ok(n) = p.bytes_to_read() {
                    if n > 0 {
                        let mut v = vec![0u8; n as usize];
                        if let Ok(k) = p.read(&mut v) {
                            self.counters.received += k as u64;
                        }
                    }
                }
            }
            None => {}
        }
        if failed {
            tracing::warn!(link = %self.name(), "closed by the other end; reopening");
            self.conn = None;
        }
    }

    /// Send one message as a MAVLink 2 frame from (`system_id`, `component_id`).
    pub fn send(&mut self, system_id: u8, component_id: u8, msg: &MavMessage) {
        let mut frame = Vec::with_capacity(280);
        let header = mavlink::MavHeader {
            system_id: system_id.into(),
            component_id,
            sequence: self.seq,
        };
        if mavlink::write_v2_msg(&mut frame, header, msg).is_err() {
            self.counters.dropped += 1;
            return;
        }
        let r = match self.conn.as_mut() {
            None => Err(std::io::Error::new(ErrorKind::NotConnected, "down")),
            Some(Conn::Serial(p)) => p.write_all(&frame),
            Some(Conn::Tcp(s)) => s.write_all(&frame),
            Some(Conn::Udp { sock, peer }) => match peer {
                Some(p) => sock.send_to(&frame, *p).map(|_| ()),
                None => Err(std::io::Error::new(ErrorKind::NotConnected, "no peer yet")),
            },
        };
        match r {
            Ok(()) => {
                self.seq = self.seq.wrapping_add(1);
                self.counters.sent += 1;
            }
            Err(e) => {
                self.counters.dropped += 1;
                if !matches!(
                    e.kind(),
                    ErrorKind::NotConnected | ErrorKind::ConnectionRefused
                ) && matches!(self.conn, Some(Conn::Tcp(_)) | Some(Conn::Serial(_)))
                {
                    tracing::warn!(link = %self.name(), "write failed: {e}; reopening");
                    self.conn = None;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse() {
        assert_eq!(
            "/dev/ttyAMA0:921600".parse::<Endpoint>().unwrap(),
            Endpoint::Serial {
                path: "/dev/ttyAMA0".into(),
                baud: 921_600
            }
        );
        assert_eq!(
            "udpout:10.0.0.2:14550".parse::<Endpoint>().unwrap(),
            Endpoint::UdpOut("10.0.0.2:14550".into())
        );
        assert_eq!(
            "udp:0.0.0.0:14551".parse::<Endpoint>().unwrap(),
            Endpoint::UdpIn("0.0.0.0:14551".into())
        );
        assert!("tcp:host".parse::<Endpoint>().is_err());
        assert!("udpout::5".parse::<Endpoint>().is_err());
    }
}
