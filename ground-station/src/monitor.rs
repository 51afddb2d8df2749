//! Live monitor: state aggregation from bus messages, and a small HTTP/1.1 server for
//! one HTML page (inline JS and canvas, no external resources) that polls `/api/state`
//! twice a second.
//!
//! The server is a hand-written HTTP/1.1 handler on `std::net` (one thread per
//! connection, `Connection: close`): a few routes do not justify a web framework, and it
//! works without the `zenoh` feature, so the page can be tested with a fed state.
//! [`serve`] is read-only (`GET` only); [`serve_with_commands`] also passes `POST`
//! requests (`/api/unlock`, `/api/lock`, `/api/cmd`, JSON bodies up to
//! [`MAX_BODY`] bytes) to a handler, which puts them through a
//! [`crate::command::CommandGate`].
//!
//! Latency: the nodes' sensor clocks are not synchronised with the ground station, so the
//! monitor reports the **age** of the last message (time since it arrived) and the rate,
//! not an end-to-end latency.

use std::collections::{BTreeMap, VecDeque};
use std::io::{BufRead, BufReader, Write};
use std::net::{TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use common::msg::{GnssFix, HealthState, Heartbeat, NavState, SelectedNav};
use common::wire::SeqTracker;
use serde_json::{json, Value};

/// A heartbeat older than this marks the node stale.
pub const STALE_AFTER: Duration = Duration::from_secs(1);
/// Points kept in the track.
pub const TRACK_POINTS: usize = 3000;

/// Arrival statistics of one stream.
#[derive(Debug, Clone, Default)]
pub struct StreamStats {
    seq: SeqTracker,
    last_at: Option<Instant>,
    rate_hz: f64,
}

impl StreamStats {
    /// Account for a message with sequence `seq` arriving at `now`; false if it is a
    /// duplicate or out of order (not to be used for state).
    pub fn observe(&mut self, seq: u32, now: Instant) -> bool {
        let ev = self.seq.observe(seq);
        if let Some(prev) = self.last_at {
            let dt = now.saturating_duration_since(prev).as_secs_f64();
            if dt > 0.0 {
                let inst = 1.0 / dt;
                // Exponential average over about 20 messages.
                self.rate_hz = if self.rate_hz == 0.0 {
                    inst
                } else {
                    self.rate_hz + (inst - self.rate_hz) * 0.05
                };
            }
        }
        self.last_at = Some(now);
        SeqTracker::accept(ev)
    }

    /// JSON: rate, age, counts, loss fraction.
    pub fn to_json(&self, now: Instant) -> Value {
        let total = self.seq.received + self.seq.lost;
        json!({
            "rate_hz": self.rate_hz,
            "age_ms": self.last_at.map(|t| now.saturating_duration_since(t).as_secs_f64() * 1e3),
            "received": self.seq.received,
            "lost": self.seq.lost,
            "loss": if total > 0 { self.seq.lost as f64 / total as f64 } else { 0.0 },
            "restarts": self.seq.restarts,
        })
    }
}

#[derive(Debug, Clone, Default)]
struct Node {
    alive: Option<bool>,
    hb: Option<Heartbeat>,
    stats: StreamStats,
}

#[derive(Debug, Clone, Default)]
struct Est {
    nav: Option<NavState>,
    stats: StreamStats,
}

/// Everything the monitor shows.
#[derive(Debug, Clone, Default)]
pub struct MonitorState {
    nodes: BTreeMap<String, Node>,
    estimators: BTreeMap<String, Est>,
    selected: Option<SelectedNav>,
    selected_stats: StreamStats,
    gnss: Option<GnssFix>,
    gnss_stats: StreamStats,
    track: VecDeque<(f64, f64)>,
    /// Payloads refused by the subscribers (bad schema, corrupt, NaN).
    pub rejected: u64,
}

impl MonitorState {
    /// A liveliness token appeared (`true`) or disappeared.
    pub fn on_alive(&mut self, node: &str, alive: bool) {
        self.nodes.entry(node.to_string()).or_default().alive = Some(alive);
    }

    /// A heartbeat arrived.
    pub fn on_heartbeat(&mut self, seq: u32, hb: Heartbeat, now: Instant) {
        let n = self.nodes.entry(hb.node.as_str().to_string()).or_default();
        if n.stats.observe(seq, now) {
            n.hb = Some(hb);
        }
    }

    /// A `nav/<id>` state arrived.
    pub fn on_nav(&mut self, id: &str, seq: u32, nav: NavState, now: Instant) {
        let e = self.estimators.entry(id.to_string()).or_default();
        if e.stats.observe(seq, now) {
            e.nav = Some(nav);
        }
    }

    /// A `nav/selected` state arrived.
    pub fn on_selected(&mut self, seq: u32, sel: SelectedNav, now: Instant) {
        if self.selected_stats.observe(seq, now) {
            let (la, lo) = (sel.nav.lat_deg, sel.nav.lon_deg);
            if sel.nav.status >= common::msg::SolutionStatus::Degraded && (la != 0.0 || lo != 0.0) {
                let far = self
                    .track
                    .back()
                    .is_none_or(|p| (p.0 - la).abs() + (p.1 - lo).abs() > 2e-6);
                if far {
                    self.track.push_back((la, lo));
                    if self.track.len() > TRACK_POINTS {
                        self.track.pop_front();
                    }
                }
            }
            self.selected = Some(sel);
        }
    }

    /// A GNSS fix arrived.
    pub fn on_gnss(&mut self, seq: u32, fix: GnssFix, now: Instant) {
        if self.gnss_stats.observe(seq, now) {
            self.gnss = Some(fix);
        }
    }

    /// Health of a node as shown: `gone` (liveliness lost), `stale` (no heartbeat for
    /// [`STALE_AFTER`]), else the heartbeat's state.
    fn health(n: &Node, now: Instant) -> &'static str {
        if n.alive == Some(false) {
            return "gone";
        }
        match (&n.hb, n.stats.last_at) {
            (Some(_), Some(t)) if now.saturating_duration_since(t) > STALE_AFTER => "stale",
            (Some(h), _) => match h.state {
                HealthState::Starting => "starting",
                HealthState::Ok => "ok",
                HealthState::Degraded => "degraded",
                HealthState::Failed => "failed",
            },
            _ => "no heartbeat",
        }
    }

    /// The JSON served on `/api/state`.
    pub fn snapshot(&self, now: Instant) -> Value {
        let nodes: Vec<Value> = self
            .nodes
            .iter()
            .map(|(name, n)| {
                json!({
                    "name": name,
                    "alive": n.alive,
                    "health": Self::health(n, now),
                    "role": n.hb.as_ref().map(|h| format!("{:?}", h.role)),
                    "uptime_s": n.hb.as_ref().map(|h| h.uptime_ms as f64 / 1e3),
                    "msgs_in": n.hb.as_ref().map(|h| h.msgs_in),
                    "msgs_out": n.hb.as_ref().map(|h| h.msgs_out),
                    "msgs_rejected": n.hb.as_ref().map(|h| h.msgs_rejected),
                    "link": n.hb.as_ref().and_then(|h| h.link).map(|l| json!({
                        "frames_ok": l.frames_ok, "checksum_errors": l.checksum_errors,
                        "lost_frames": l.lost_frames, "reconnects": l.reconnects,
                        "bytes": l.bytes, "resyncs": l.resyncs})),
                    "heartbeat": n.stats.to_json(now),
                })
            })
            .collect();
        let sel_id = self
            .selected
            .as_ref()
            .map(|s| s.nav.estimator_id.as_str().to_string());
        let ests: Vec<Value> = self
            .estimators
            .iter()
            .map(|(id, e)| {
                let mut v = e.nav.as_ref().map_or(json!({}), nav_json);
                v["id"] = json!(id);
                v["selected"] = json!(sel_id.as_deref() == Some(id.as_str()));
                v["stream"] = e.stats.to_json(now);
                v
            })
            .collect();
        json!({
            "nodes": nodes,
            "estimators": ests,
            "selected": self.selected.as_ref().map(|s| {
                let mut v = nav_json(&s.nav);
                v["id"] = json!(s.nav.estimator_id.as_str());
                v["switches"] = json!(s.switches);
                v["reason"] = json!(format!("{:?}", s.reason));
                v["manual"] = json!(s.manual);
                v["stream"] = self.selected_stats.to_json(now);
                v
            }),
            "gnss": self.gnss.as_ref().map(|g| json!({
                "fix": g.fix.code(), "fix_name": format!("{:?}", g.fix), "num_sv": g.num_sv,
                "hdop": g.hdop, "vdop": g.vdop, "pdop": g.pdop, "hacc_m": g.hacc_m,
                "lat_deg": g.lat_deg, "lon_deg": g.lon_deg, "h_m": g.height_ellipsoid_m,
                "stream": self.gnss_stats.to_json(now),
            })),
            "track": self.track.iter().map(|p| [p.0, p.1]).collect::<Vec<_>>(),
            "rejected": self.rejected,
        })
    }
}

fn nav_json(n: &NavState) -> Value {
    let t = &n.test_ratios;
    json!({
        "variant": n.variant.as_str(),
        "status": format!("{:?}", n.status),
        "roll_deg": n.roll_deg, "pitch_deg": n.pitch_deg, "yaw_deg": n.yaw_deg,
        "lat_deg": n.lat_deg, "lon_deg": n.lon_deg, "h_m": n.height_m,
        "ground_speed_mps": n.vel_ned_mps[0].hypot(n.vel_ned_mps[1]),
        "climb_mps": -n.vel_ned_mps[2],
        "test_ratios": {"gnss_pos": t.gnss_pos, "gnss_vel": t.gnss_vel, "height": t.height,
                        "heading": t.heading, "mag": t.mag, "max": t.max()},
        "sigma_pos_m": n.sigma.pos_ned_m,
        "resets": n.resets.reinit,
    })
}

/// The monitor page.
pub const PAGE: &str = include_str!("monitor.html");

/// A running HTTP server; stops when dropped.
pub struct Server {
    /// Address it listens on.
    pub addr: std::net::SocketAddr,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Drop for Server {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        // Wake the accept loop.
        let _ = TcpStream::connect_timeout(&self.addr, Duration::from_millis(200));
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Largest `POST` body accepted, bytes.
pub const MAX_BODY: usize = 4096;

/// Handler of `POST` requests: `(path, body)` → (HTTP status code, JSON reply).
pub type PostHandler = dyn Fn(&str, &[u8]) -> (u16, Value) + Send + Sync;

/// Serve `GET /` (the page) and `GET /api/state` (`state()` as JSON) on `addr`;
/// every other method is refused (read-only).
pub fn serve<F>(addr: &str, state: F) -> std::io::Result<Server>
where
    F: Fn() -> Value + Send + Sync + 'static,
{
    serve_inner(addr, state, None)
}

/// [`serve`], and `POST` requests handed to `post` (which decides what is allowed).
pub fn serve_with_commands<F>(
    addr: &str,
    state: F,
    post: Arc<PostHandler>,
) -> std::io::Result<Server>
where
    F: Fn() -> Value + Send + Sync + 'static,
{
    serve_inner(addr, state, Some(post))
}

fn serve_inner<F>(addr: &str, state: F, post: Option<Arc<PostHandler>>) -> std::io::Result<Server>
where
    F: Fn() -> Value + Send + Sync + 'static,
{
    let listener = TcpListener::bind(addr)?;
    let local = listener.local_addr()?;
    let stop = Arc::new(AtomicBool::new(false));
    let st = stop.clone();
    let state = Arc::new(state);
    let thread = std::thread::Builder::new()
        .name("monitor-http".into())
        .spawn(move || {
            for conn in listener.incoming() {
                if st.load(Ordering::Relaxed) {
                    break;
                }
                let Ok(c) = conn else { continue };
                let state = state.clone();
                let post = post.clone();
                let _ = std::thread::Builder::new()
                    .name("monitor-conn".into())
                    .spawn(move || {
                        if let Err(e) = handle(c, &*state, post.as_deref()) {
                            tracing::debug!("http connection: {e}");
                        }
                    });
            }
        })?;
    Ok(Server {
        addr: local,
        stop,
        thread: Some(thread),
    })
}

fn status_text(code: u16) -> &'static str {
    match code {
        200 => "200 OK",
        400 => "400 Bad Request",
        403 => "403 Forbidden",
        404 => "404 Not Found",
        413 => "413 Payload Too Large",
        429 => "429 Too Many Requests",
        502 => "502 Bad Gateway",
        _ => "500 Internal Server Error",
    }
}

fn handle(
    mut c: TcpStream,
    state: &dyn Fn() -> Value,
    post: Option<&PostHandler>,
) -> std::io::Result<()> {
    c.set_read_timeout(Some(Duration::from_secs(5)))?;
    let mut r = BufReader::new(c.try_clone()?);
    let mut line = String::new();
    r.read_line(&mut line)?;
    // Headers (bounded); only Content-Length is used.
    let mut h = String::new();
    let mut content_length = 0usize;
    for _ in 0..100 {
        h.clear();
        if r.read_line(&mut h)? == 0 || h == "\r\n" || h == "\n" {
            break;
        }
        if let Some((k, v)) = h.split_once(':') {
            if k.trim().eq_ignore_ascii_case("content-length") {
                content_length = v.trim().parse().unwrap_or(usize::MAX);
            }
        }
    }
    let mut parts = line.split_whitespace();
    let method = parts.next().unwrap_or("");
    let path = parts.next().unwrap_or("");
    // The body is read whatever the method: closing the socket with unread request
    // bytes makes the kernel answer with a reset, which can destroy the response
    // before the client has read it.
    let body_in = if content_length <= MAX_BODY {
        let mut b = vec![0u8; content_length];
        std::io::Read::read_exact(&mut r, &mut b)?;
        Some(b)
    } else {
        None
    };
    let post = post.filter(|_| method == "POST");
    let (status, ctype, body) = if let Some(p) = post {
        let (code, v) = match &body_in {
            None => (413, json!({"ok": false, "error": "body too large"})),
            Some(b) => p(path, b),
        };
        (status_text(code), "application/json", v.to_string())
    } else if method != "GET" {
        (
            "405 Method Not Allowed",
            "text/plain",
            "read-only monitor: GET only\n".to_string(),
        )
    } else {
        match path.split('?').next().unwrap_or("") {
            "/" | "/index.html" => ("200 OK", "text/html; charset=utf-8", PAGE.to_string()),
            "/api/state" => ("200 OK", "application/json", state().to_string()),
            _ => ("404 Not Found", "text/plain", "not found\n".to_string()),
        }
    };
    write!(
        c,
        "HTTP/1.1 {status}\r\nContent-Type: {ctype}\r\nContent-Length: {}\r\nCache-Control: no-store\r\nConnection: close\r\n\r\n",
        body.len()
    )?;
    c.write_all(body.as_bytes())?;
    c.flush()
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::msg::{name, FixType, SolutionStatus, TestRatios};

    pub(crate) fn nav(id: &str, lat: f64) -> NavState {
        NavState {
            estimator_id: name(id).unwrap(),
            variant: name("eskf").unwrap(),
            status: SolutionStatus::Valid,
            quat_nb: [1.0, 0.0, 0.0, 0.0],
            roll_deg: 5.0,
            pitch_deg: -2.0,
            yaw_deg: 90.0,
            vel_ned_mps: [3.0, 4.0, -1.0],
            lat_deg: lat,
            lon_deg: 14.0,
            height_m: 300.0,
            test_ratios: TestRatios {
                gnss_pos: Some(0.4),
                ..Default::default()
            },
            ..Default::default()
        }
    }

    #[test]
    fn aggregation_rates_loss_health_and_selection() {
        let mut s = MonitorState::default();
        let t0 = Instant::now();
        for i in 0..10u32 {
            // seq 5 is missing: one lost.
            let seq = if i >= 5 { i + 1 } else { i };
            s.on_heartbeat(
                seq,
                Heartbeat {
                    node: name("w1").unwrap(),
                    state: HealthState::Ok,
                    ..Default::default()
                },
                t0 + Duration::from_millis(100 * u64::from(i)),
            );
            s.on_nav(
                "w1",
                i,
                nav("w1", 50.0 + f64::from(i) * 1e-4),
                t0 + Duration::from_millis(10 * u64::from(i)),
            );
            s.on_selected(
                i,
                SelectedNav {
                    nav: nav("w1", 50.0 + f64::from(i) * 1e-4),
                    switches: 1,
                    ..Default::default()
                },
                t0,
            );
        }
        s.on_alive("w2", true);
        s.on_gnss(
            0,
            GnssFix {
                fix: FixType::Fix3D,
                num_sv: 11,
                hdop: Some(0.9),
                ..Default::default()
            },
            t0,
        );
        let now = t0 + Duration::from_millis(950);
        let v = s.snapshot(now);
        let w1 = v["nodes"]
            .as_array()
            .unwrap()
            .iter()
            .find(|n| n["name"] == "w1")
            .unwrap();
        assert_eq!(w1["health"], "ok");
        assert_eq!(w1["heartbeat"]["lost"], 1);
        let rate = w1["heartbeat"]["rate_hz"].as_f64().unwrap();
        assert!((rate - 10.0).abs() < 0.5, "{rate}");
        let w2 = v["nodes"]
            .as_array()
            .unwrap()
            .iter()
            .find(|n| n["name"] == "w2")
            .unwrap();
        assert_eq!(w2["health"], "no heartbeat");
        assert_eq!(v["estimators"][0]["selected"], true);
        assert_eq!(
            v["estimators"][0]["test_ratios"]["gnss_pos"]
                .as_f64()
                .unwrap() as f32,
            0.4
        );
        assert_eq!(v["selected"]["ground_speed_mps"], 5.0);
        assert_eq!(v["track"].as_array().unwrap().len(), 10);
        assert_eq!(v["gnss"]["num_sv"], 11);
        // Stale after a second without heartbeat, gone when liveliness drops.
        let v = s.snapshot(t0 + Duration::from_secs(3));
        assert_eq!(v["nodes"][0]["health"], "stale");
        s.on_alive("w1", false);
        assert_eq!(s.snapshot(now)["nodes"][0]["health"], "gone");
        // A duplicate does not replace the state.
        s.on_nav("w1", 9, nav("w1", 10.0), now);
        assert_ne!(s.snapshot(now)["estimators"][0]["lat_deg"], 10.0);
    }

    #[test]
    fn http_serves_page_and_state_read_only() {
        let srv = serve("127.0.0.1:0", || json!({"x": 1})).unwrap();
        let get = |req: &str| {
            let mut c = TcpStream::connect(srv.addr).unwrap();
            c.write_all(req.as_bytes()).unwrap();
            let mut s = String::new();
            std::io::Read::read_to_string(&mut c, &mut s).unwrap();
            s
        };
        let r = get("GET /api/state HTTP/1.1\r\nHost: x\r\n\r\n");
        assert!(
            r.starts_with("HTTP/1.1 200 OK") && r.ends_with("{\"x\":1}"),
            "{r}"
        );
        let r = get("GET / HTTP/1.1\r\n\r\n");
        assert!(r.contains("<canvas") && !r.contains("src=\"http"));
        assert!(get("POST /api/state HTTP/1.1\r\n\r\n").starts_with("HTTP/1.1 405"));
        assert!(get("GET /nope HTTP/1.1\r\n\r\n").starts_with("HTTP/1.1 404"));
        // A GET whose body arrives after its headers gets the whole response. The
        // server reads every declared body before answering: closing a socket with
        // request bytes unread makes the kernel send a reset, which made the unlock
        // test's client (headers and body in separate writes) fail now and then with
        // "connection reset" (timing-dependent; this checks the late-body path).
        for _ in 0..3 {
            let mut c = TcpStream::connect(srv.addr).unwrap();
            c.write_all(b"GET /api/state HTTP/1.1\r\nContent-Length: 2\r\n\r\n")
                .unwrap();
            std::thread::sleep(Duration::from_millis(30));
            c.write_all(b"{}").unwrap();
            std::thread::sleep(Duration::from_millis(30));
            let mut r = String::new();
            std::io::Read::read_to_string(&mut c, &mut r).unwrap();
            assert!(r.ends_with("{\"x\":1}"), "{r}");
        }
    }
}
