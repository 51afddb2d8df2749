//! `uavnav-ground foxglove`: the Zenoh topics, live, over Foxglove's WebSocket protocol
//! (`foxglove.websocket.v1`), so Foxglove (app or web) connects to
//! `ws://<ground station>:8765` and shows map, attitude and plots without a bridge.
//!
//! Every sample on the recorded key expression goes through the same translation as the
//! MCAP recorder ([`crate::foxglove_schemas`]): its JSON form with the JSON Schema of its
//! type on its own key, plus `foxglove.LocationFix`, `foxglove.PoseInFrame`,
//! `foxglove.FrameTransform` and `foxglove.Log` channels. Channels are advertised as
//! their first sample arrives; a client receives the messages of the channels it
//! subscribed to as binary `Message Data` frames (opcode 1, subscription id, reception
//! time in UNIX ns, JSON payload).
//!
//! A small server on `tokio-tungstenite` rather than the `foxglove` crate (Foxglove's Rust
//! SDK): the protocol subset a live view needs (server info, advertise, subscribe,
//! unsubscribe, message data) is a few hundred lines on the tokio runtime already in use,
//! while the SDK brings its own runtime management, protobuf schema set and a far larger
//! dependency tree to every ground-station build.
//!
//! Limits, so a slow or hostile client on the ground network cannot exhaust the station:
//! at most `max_clients` connections (more are closed at once), a WebSocket handshake must
//! complete within 5 s, a frame that cannot be written within 5 s closes the connection,
//! and a client that falls behind loses messages (counted, reported with a `status`
//! message) instead of growing a queue.

use std::collections::{HashMap, HashSet};
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use futures_util::{SinkExt, StreamExt};
use serde_json::{json, Value};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::broadcast;
use tokio_tungstenite::tungstenite::handshake::server::{ErrorResponse, Request, Response};
use tokio_tungstenite::tungstenite::http::{HeaderValue, StatusCode};
use tokio_tungstenite::tungstenite::Message;
use zenoh::sample::SampleKind;

use crate::foxglove_schemas::{schema_text, Translator, MESSAGE_ENCODING, SCHEMA_ENCODING};

/// The WebSocket subprotocol served.
pub const SUBPROTOCOL: &str = "foxglove.websocket.v1";

/// Errors of the server.
#[derive(Debug, thiserror::Error)]
pub enum FoxgloveError {
    /// The listening socket could not be opened.
    #[error("cannot listen on {addr}: {source}")]
    Listen {
        /// Address asked for.
        addr: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// Zenoh refused the subscription.
    #[error("zenoh: {0}")]
    Zenoh(String),
}

/// Server options.
#[derive(Debug, Clone)]
pub struct Options {
    /// Most simultaneous clients.
    pub max_clients: usize,
    /// Messages a client may fall behind before it loses them.
    pub queue: usize,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            max_clients: 16,
            queue: 4096,
        }
    }
}

/// One advertised channel.
#[derive(Debug)]
struct Channel {
    id: u32,
    topic: String,
    schema_name: &'static str,
}

impl Channel {
    fn advertisement(&self) -> Value {
        json!({
            "id": self.id,
            "topic": self.topic,
            "encoding": MESSAGE_ENCODING,
            "schemaName": self.schema_name,
            "schema": schema_text(self.schema_name).unwrap_or("{}"),
            "schemaEncoding": SCHEMA_ENCODING,
        })
    }
}

#[derive(Clone, Debug)]
enum Event {
    Advertise(Arc<Channel>),
    Data {
        channel: u32,
        log_time_ns: u64,
        json: Arc<Vec<u8>>,
    },
}

struct Hub {
    translator: Translator,
    channels: HashMap<(String, &'static str), Arc<Channel>>,
    next_id: u32,
}

/// Counters of a running server.
#[derive(Debug, Default)]
pub struct Stats {
    /// Samples received from Zenoh.
    pub samples: AtomicU64,
    /// Samples that could not be translated (another schema version, not JSON).
    pub untranslatable: AtomicU64,
    /// Message frames sent to clients.
    pub sent: AtomicU64,
    /// Messages clients lost by falling behind.
    pub lagged: AtomicU64,
    /// Connections refused (client limit, failed handshake).
    pub refused: AtomicU64,
    /// Clients connected now.
    pub clients: AtomicUsize,
}

/// A running server; dropping it stops the Zenoh subscription (the listener task ends
/// with the runtime).
pub struct Server {
    /// The address it listens on.
    pub addr: SocketAddr,
    /// Its counters.
    pub stats: Arc<Stats>,
    _sub: zenoh::pubsub::Subscriber<()>,
    task: tokio::task::JoinHandle<()>,
}

impl Drop for Server {
    fn drop(&mut self) {
        self.task.abort();
    }
}

fn unix_ns(t: SystemTime) -> u64 {
    t.duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos().min(u128::from(u64::MAX)) as u64)
}

/// Serve the samples of `key_expr` on `session` to Foxglove clients on `listen`
/// (`127.0.0.1:8765`; port 0 picks one, see [`Server::addr`]).
pub async fn serve(
    session: &zenoh::Session,
    key_expr: &str,
    listen: &str,
    opts: Options,
) -> Result<Server, FoxgloveError> {
    let listener = TcpListener::bind(listen)
        .await
        .map_err(|source| FoxgloveError::Listen {
            addr: listen.to_string(),
            source,
        })?;
    let addr = listener
        .local_addr()
        .map_err(|source| FoxgloveError::Listen {
            addr: listen.to_string(),
            source,
        })?;
    let (tx, _) = broadcast::channel::<Event>(opts.queue.max(16));
    let hub = Arc::new(Mutex::new(Hub {
        translator: Translator::new(),
        channels: HashMap::new(),
        next_id: 1,
    }));
    let stats = Arc::new(Stats::default());
    let (h, t, st) = (hub.clone(), tx.clone(), stats.clone());
    let sub = session
        .declare_subscriber(key_expr.to_string())
        .callback(move |s| {
            if s.kind() != SampleKind::Put {
                return;
            }
            st.samples.fetch_add(1, Ordering::Relaxed);
            let log = unix_ns(SystemTime::now());
            let publish = s
                .timestamp()
                .map_or(log, |ts| unix_ns(ts.get_time().to_system_time()));
            let payload = s.payload().to_bytes();
            let Ok(mut guard) = h.lock() else { return };
            let hub = &mut *guard;
            let out = match hub
                .translator
                .translate(s.key_expr().as_str(), &payload, log, publish)
            {
                Ok(o) => o,
                Err(_) => {
                    st.untranslatable.fetch_add(1, Ordering::Relaxed);
                    return;
                }
            };
            for m in out {
                let key = (m.topic.clone(), m.schema_name);
                let ch = match hub.channels.get(&key) {
                    Some(c) => c.clone(),
                    None => {
                        let c = Arc::new(Channel {
                            id: hub.next_id,
                            topic: m.topic.clone(),
                            schema_name: m.schema_name,
                        });
                        hub.next_id += 1;
                        hub.channels.insert(key, c.clone());
                        let _ = t.send(Event::Advertise(c.clone()));
                        c
                    }
                };
                // No receiver (no client) is not an error.
                let _ = t.send(Event::Data {
                    channel: ch.id,
                    log_time_ns: log,
                    json: Arc::new(m.json),
                });
            }
        })
        .await
        .map_err(|e| FoxgloveError::Zenoh(e.to_string()))?;
    let st = stats.clone();
    let task = tokio::spawn(async move {
        loop {
            let (stream, peer) = match listener.accept().await {
                Ok(x) => x,
                Err(e) => {
                    tracing::warn!("accept failed: {e}");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                    continue;
                }
            };
            if st.clients.load(Ordering::Relaxed) >= opts.max_clients {
                st.refused.fetch_add(1, Ordering::Relaxed);
                tracing::warn!(%peer, "refused: {} clients already", opts.max_clients);
                drop(stream);
                continue;
            }
            st.clients.fetch_add(1, Ordering::Relaxed);
            let (hub, rx, st2) = (hub.clone(), tx.subscribe(), st.clone());
            tokio::spawn(async move {
                if let Err(e) = client(stream, peer, hub, rx, &st2).await {
                    tracing::info!(%peer, "client ended: {e}");
                }
                st2.clients.fetch_sub(1, Ordering::Relaxed);
            });
        }
    });
    Ok(Server {
        addr,
        stats,
        _sub: sub,
        task,
    })
}

const WRITE_TIMEOUT: Duration = Duration::from_secs(5);
const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(5);

fn subprotocol_check(req: &Request, mut resp: Response) -> Result<Response, ErrorResponse> {
    let offered = req
        .headers()
        .get_all("Sec-WebSocket-Protocol")
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(','))
        .any(|p| p.trim() == SUBPROTOCOL);
    if !offered {
        let mut e = ErrorResponse::new(Some(format!("subprotocol {SUBPROTOCOL} required")));
        *e.status_mut() = StatusCode::BAD_REQUEST;
        return Err(e);
    }
    resp.headers_mut().insert(
        "Sec-WebSocket-Protocol",
        HeaderValue::from_static(SUBPROTOCOL),
    );
    Ok(resp)
}

async fn client(
    stream: TcpStream,
    peer: SocketAddr,
    hub: Arc<Mutex<Hub>>,
    mut rx: broadcast::Receiver<Event>,
    stats: &Stats,
) -> Result<(), String> {
    let _ = stream.set_nodelay(true);
    let ws = tokio::time::timeout(
        HANDSHAKE_TIMEOUT,
        tokio_tungstenite::accept_hdr_async(stream, subprotocol_check),
    )
    .await
    .map_err(|_| {
        stats.refused.fetch_add(1, Ordering::Relaxed);
        "handshake timed out".to_string()
    })?
    .map_err(|e| {
        stats.refused.fetch_add(1, Ordering::Relaxed);
        format!("handshake: {e}")
    })?;
    tracing::info!(%peer, "foxglove client connected");
    let (mut sink, mut source) = ws.split();
    async fn send(
        sink: &mut (impl futures_util::Sink<Message, Error = tokio_tungstenite::tungstenite::Error>
                  + Unpin),
        m: Message,
    ) -> Result<(), String> {
        tokio::time::timeout(WRITE_TIMEOUT, sink.send(m))
            .await
            .map_err(|_| "write timed out (slow client)".to_string())?
            .map_err(|e| e.to_string())
    }
    let info = json!({
        "op": "serverInfo",
        "name": concat!("uavnav-ground ", env!("CARGO_PKG_VERSION")),
        "capabilities": [],
        "supportedEncodings": [],
        "metadata": {
            "schema_version": common::wire::SCHEMA_VERSION.to_string(),
            "schema": common::wire::schema::file_name(),
        },
        "sessionId": unix_ns(SystemTime::now()).to_string(),
    });
    send(&mut sink, Message::text(info.to_string())).await?;
    // Channels that exist already (the receiver was created before this snapshot, so a
    // channel advertised in between arrives twice and is sent once).
    let existing: Vec<Arc<Channel>> = hub
        .lock()
        .map(|h| h.channels.values().cloned().collect())
        .unwrap_or_default();
    let mut advertised: HashSet<u32> = existing.iter().map(|c| c.id).collect();
    if !existing.is_empty() {
        let chans: Vec<Value> = existing.iter().map(|c| c.advertisement()).collect();
        send(
            &mut sink,
            Message::text(json!({"op": "advertise", "channels": chans}).to_string()),
        )
        .await?;
    }
    // channel id → subscription ids
    let mut subs: HashMap<u32, Vec<u32>> = HashMap::new();
    let mut sub_channel: HashMap<u32, u32> = HashMap::new();
    loop {
        tokio::select! {
            m = source.next() => {
                let m = match m {
                    None => return Ok(()),
                    Some(Err(e)) => return Err(e.to_string()),
                    Some(Ok(m)) => m,
                };
                match m {
                    Message::Text(t) => {
                        if let Some(reply) = handle_op(t.as_str(), &advertised, &mut subs, &mut sub_channel) {
                            send(&mut sink, Message::text(reply.to_string())).await?;
                        }
                    }
                    Message::Close(_) => return Ok(()),
                    Message::Ping(p) => send(&mut sink, Message::Pong(p)).await?,
                    _ => {}
                }
            }
            e = rx.recv() => {
                match e {
                    Ok(Event::Advertise(c)) => {
                        if advertised.insert(c.id) {
                            let a = json!({"op": "advertise", "channels": [c.advertisement()]});
                            send(&mut sink, Message::text(a.to_string())).await?;
                        }
                    }
                    Ok(Event::Data { channel, log_time_ns, json }) => {
                        if let Some(ids) = subs.get(&channel) {
                            for id in ids.clone() {
                                let mut b = Vec::with_capacity(13 + json.len());
                                b.push(0x01);
                                b.extend_from_slice(&id.to_le_bytes());
                                b.extend_from_slice(&log_time_ns.to_le_bytes());
                                b.extend_from_slice(&json);
                                send(&mut sink, Message::binary(b)).await?;
                                stats.sent.fetch_add(1, Ordering::Relaxed);
                            }
                        }
                    }
                    Err(broadcast::error::RecvError::Lagged(n)) => {
                        stats.lagged.fetch_add(n, Ordering::Relaxed);
                        let s = json!({"op": "status", "level": 1,
                            "message": format!("client fell behind: {n} messages dropped")});
                        send(&mut sink, Message::text(s.to_string())).await?;
                    }
                    Err(broadcast::error::RecvError::Closed) => return Ok(()),
                }
            }
        }
    }
}

/// Handle one client operation; the `status` message to send back, if any.
fn handle_op(
    text: &str,
    advertised: &HashSet<u32>,
    subs: &mut HashMap<u32, Vec<u32>>,
    sub_channel: &mut HashMap<u32, u32>,
) -> Option<Value> {
    let status = |level: u8, message: String| {
        Some(json!({"op": "status", "level": level, "message": message}))
    };
    let v: Value = match serde_json::from_str(text) {
        Ok(v) => v,
        Err(e) => return status(2, format!("not JSON: {e}")),
    };
    match v["op"].as_str() {
        Some("subscribe") => {
            let mut bad = Vec::new();
            for s in v["subscriptions"].as_array().into_iter().flatten() {
                let (Some(id), Some(ch)) = (s["id"].as_u64(), s["channelId"].as_u64()) else {
                    bad.push(s.to_string());
                    continue;
                };
                let (id, ch) = (id as u32, ch as u32);
                if !advertised.contains(&ch) {
                    bad.push(format!("channel {ch} does not exist"));
                    continue;
                }
                if let Some(old) = sub_channel.insert(id, ch) {
                    if let Some(v) = subs.get_mut(&old) {
                        v.retain(|x| *x != id);
                    }
                }
                subs.entry(ch).or_default().push(id);
            }
            if bad.is_empty() {
                None
            } else {
                status(2, format!("subscriptions refused: {}", bad.join("; ")))
            }
        }
        Some("unsubscribe") => {
            for id in v["subscriptionIds"].as_array().into_iter().flatten() {
                if let Some(id) = id.as_u64().map(|x| x as u32) {
                    if let Some(ch) = sub_channel.remove(&id) {
                        if let Some(v) = subs.get_mut(&ch) {
                            v.retain(|x| *x != id);
                        }
                    }
                }
            }
            None
        }
        Some(op) => status(1, format!("operation {op} is not supported by this server")),
        None => status(2, "message without \"op\"".into()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn subscribe_and_unsubscribe() {
        let adv: HashSet<u32> = [1, 2].into();
        let (mut subs, mut sc) = (HashMap::new(), HashMap::new());
        let r = handle_op(
            r#"{"op":"subscribe","subscriptions":[{"id":7,"channelId":1},{"id":8,"channelId":9}]}"#,
            &adv,
            &mut subs,
            &mut sc,
        );
        assert_eq!(subs.get(&1), Some(&vec![7]));
        assert!(r.unwrap()["message"]
            .as_str()
            .unwrap()
            .contains("channel 9 does not exist"));
        // Re-using a subscription id moves it.
        handle_op(
            r#"{"op":"subscribe","subscriptions":[{"id":7,"channelId":2}]}"#,
            &adv,
            &mut subs,
            &mut sc,
        );
        assert_eq!((subs[&1].len(), subs[&2].clone()), (0, vec![7]));
        assert!(handle_op(
            r#"{"op":"unsubscribe","subscriptionIds":[7]}"#,
            &adv,
            &mut subs,
            &mut sc
        )
        .is_none());
        assert!(subs[&2].is_empty());
        assert!(handle_op("nonsense", &adv, &mut subs, &mut sc).is_some());
    }
}
