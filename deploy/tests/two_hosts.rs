//! Two hosts, one radio: the aircraft stack in one Linux network namespace, the ground
//! station in another, joined only by a UDP proxy (the "radio", a thread of this test in a
//! third namespace) that carries the QUIC link and can cut it, lose and delay packets.
//!
//! Everything runs from the shipped files: deploy/zenoh/*.json5 (only `/etc/uavnav/` is
//! replaced by this test's directory), deploy/scripts/make-certs.sh, the router
//! deploy/scripts/uavnav-router (Zenoh 1.10 from the `eclipse-zenoh` Python package), the
//! workspace's process binaries, and deploy/tests/zenoh_probe.py (an independent Zenoh
//! client) on each side. One setup, then the claims in order:
//!
//! 1. budgets: the ground gets every radio key at its own downsampling budget
//!    (`nav/selected` 5 Hz beside two estimators at 5 Hz each, each node's heartbeat 2 Hz)
//!    while the aircraft runs them at full rate;
//! 2. security: logins, mutual TLS, the server name, and the access control, each negative
//!    next to the same action succeeding where it is allowed;
//! 3. a selection command from the ground monitor works, and is refused without the
//!    monitor's code or without the ground station's login;
//! 4. the radio is cut for 30 s: the aircraft's CAN and RS-232 outputs go on without a gap,
//!    the ground monitor reports the age of the lost stream, the ground reconnects by itself
//!    and its recording shows the gap;
//! 5. 20 % loss and 300 ms delay each way: the ground still gets `nav/selected` at its
//!    budget (≥ 0.8 × of the messages published over 30 s delivered), no backlog that grows, while the lower
//!    priorities thin out.
//!
//! Needs root (namespaces), `ip`, `openssl`, python3 with eclipse-zenoh 1.10 and mcap, and
//! the binaries of `cargo build --workspace`. Skipped when not root unless
//! `UAVNAV_REQUIRE_NETNS` is set (then it fails).

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Write};
use std::net::{SocketAddr, UdpSocket};
use std::os::fd::AsFd;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use serde_json::{json, Value};

/// Length of the lossy-radio measurement, s (see the rate bound there).
const LOSSY_WINDOW_S: u64 = 30;
/// Oldest `nav/selected` the ground may get over the lossy radio, s: stalls measured
/// 3.4–6.9 s (lost retransmissions in a row double QUIC's probe timeout each time); a
/// backlog that grows would reach the window's length.
const LOSSY_AGE_MAX_S: u64 = 15;

const VEHICLE: &str = "ul-01";
const CODE: &str = "4711";
/// The aircraft's address towards the radio, and the radio's address the ground dials
/// (the shipped `connect` of ground-router.json5).
const AIRCRAFT_IP: &str = "10.20.0.1";
const RADIO_UP_IP: &str = "10.20.0.2";
const RADIO_GROUND_IP: &str = "10.10.0.1";
const GROUND_IP: &str = "10.10.0.2";

/// `nav/selected`'s budget on the radio (`deploy/zenoh/aircraft-router.json5`).
const SELECTED_BUDGET_HZ: f64 = 5.0;

fn manifest() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn now_s() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
}

fn sh(cmd: &str, args: &[&str]) {
    let out = Command::new(cmd)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("{cmd}: {e}"));
    assert!(
        out.status.success(),
        "{cmd} {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Whether this test runs: it is skipped only when not root and `UAVNAV_REQUIRE_NETNS` is
/// unset; otherwise a missing tool fails it.
fn can_run() -> bool {
    use std::os::unix::fs::MetadataExt;
    let required = std::env::var_os("UAVNAV_REQUIRE_NETNS").is_some();
    let root = std::fs::metadata("/proc/self").is_ok_and(|m| m.uid() == 0);
    if !root && !required {
        eprintln!("skipped: needs root (set UAVNAV_REQUIRE_NETNS to fail instead)");
        return false;
    }
    assert!(root, "UAVNAV_REQUIRE_NETNS is set but this test needs root");
    let python = Command::new("python3")
        .args(["-c", "import zenoh, mcap"])
        .output()
        .is_ok_and(|o| o.status.success());
    assert!(
        python,
        "needs python3 with eclipse-zenoh==1.10.2 and mcap (pip install eclipse-zenoh==1.10.2 mcap)"
    );
    for (tool, arg) in [("ip", "-V"), ("openssl", "version")] {
        let ok = Command::new(tool)
            .arg(arg)
            .output()
            .is_ok_and(|o| o.status.success());
        assert!(ok, "needs `{tool}`");
    }
    true
}

/// Three network namespaces (aircraft, radio, ground), deleted on drop.
struct Netns {
    air: String,
    radio: String,
    ground: String,
}

impl Netns {
    fn new() -> Self {
        let id = std::process::id();
        let n = Netns {
            air: format!("uavnav-air-{id}"),
            radio: format!("uavnav-radio-{id}"),
            ground: format!("uavnav-gnd-{id}"),
        };
        for ns in [&n.air, &n.radio, &n.ground] {
            sh("ip", &["netns", "add", ns]);
            sh("ip", &["-n", ns, "link", "set", "lo", "up"]);
        }
        // aircraft `ra` <-> radio `ar`; ground `rg` <-> radio `gr`; no routing between them:
        // the proxy is the only way across.
        let (a, r, g) = (n.air.as_str(), n.radio.as_str(), n.ground.as_str());
        sh(
            "ip",
            &[
                "-n", a, "link", "add", "ra", "type", "veth", "peer", "name", "ar", "netns", r,
            ],
        );
        sh(
            "ip",
            &[
                "-n", g, "link", "add", "rg", "type", "veth", "peer", "name", "gr", "netns", r,
            ],
        );
        for (ns, dev, addr) in [
            (a, "ra", AIRCRAFT_IP),
            (r, "ar", RADIO_UP_IP),
            (r, "gr", RADIO_GROUND_IP),
            (g, "rg", GROUND_IP),
        ] {
            sh(
                "ip",
                &["-n", ns, "addr", "add", &format!("{addr}/24"), "dev", dev],
            );
            sh("ip", &["-n", ns, "link", "set", dev, "up"]);
        }
        n
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        for ns in [&self.air, &self.radio, &self.ground] {
            let _ = Command::new("ip").args(["netns", "del", ns]).status();
        }
    }
}

/// Run the calling thread's later sockets in network namespace `ns`.
fn enter_netns(ns: &str) {
    let f = std::fs::File::open(format!("/run/netns/{ns}")).expect("open netns");
    nix::sched::setns(f.as_fd(), nix::sched::CloneFlags::CLONE_NEWNET).expect("setns");
}

/// What the radio does to each datagram.
#[derive(Default)]
struct Radio {
    cut: AtomicBool,
    loss_per_mille: AtomicU32,
    delay_ms: AtomicU32,
    stop: AtomicBool,
    /// Bytes offered to the radio towards the ground (before loss), and datagrams.
    bytes_down: AtomicU64,
    datagrams_down: AtomicU64,
}

impl Radio {
    /// (bytes, datagrams) offered towards the ground so far.
    fn down(&self) -> (u64, u64) {
        (
            self.bytes_down.load(Ordering::Relaxed),
            self.datagrams_down.load(Ordering::Relaxed),
        )
    }
}

struct Datagram {
    due: Instant,
    sock: Arc<UdpSocket>,
    to: Option<SocketAddr>,
    bytes: Vec<u8>,
}

/// The radio: a UDP proxy in namespace `ns` from `listen` (the ground side) to `upstream`
/// (the aircraft), one upstream socket per ground source address; cut, loss and delay
/// apply to both directions.
fn spawn_radio(ns: String, listen: SocketAddr, upstream: SocketAddr, radio: Arc<Radio>) {
    std::thread::spawn(move || {
        enter_netns(&ns);
        let (tx, rx) = mpsc::channel::<Datagram>();
        std::thread::spawn(move || {
            for d in rx {
                let wait = d.due.saturating_duration_since(Instant::now());
                std::thread::sleep(wait);
                let _ = match d.to {
                    Some(to) => d.sock.send_to(&d.bytes, to),
                    None => d.sock.send(&d.bytes),
                };
            }
        });
        let seed = AtomicU32::new(0x9E37_79B9);
        let send = move |tx: &mpsc::Sender<Datagram>,
                         r: &Radio,
                         sock: &Arc<UdpSocket>,
                         to,
                         bytes: &[u8]| {
            if r.cut.load(Ordering::Relaxed) {
                return;
            }
            // xorshift32
            let mut x = seed.load(Ordering::Relaxed);
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            seed.store(x, Ordering::Relaxed);
            if x % 1000 < r.loss_per_mille.load(Ordering::Relaxed) {
                return;
            }
            let due =
                Instant::now() + Duration::from_millis(r.delay_ms.load(Ordering::Relaxed).into());
            let _ = tx.send(Datagram {
                due,
                sock: sock.clone(),
                to,
                bytes: bytes.to_vec(),
            });
        };
        let send = Arc::new(send);
        let down = Arc::new(UdpSocket::bind(listen).expect("radio bind"));
        down.set_read_timeout(Some(Duration::from_millis(200)))
            .unwrap();
        let mut ups: BTreeMap<SocketAddr, Arc<UdpSocket>> = BTreeMap::new();
        let mut buf = vec![0u8; 65_536];
        while !radio.stop.load(Ordering::Relaxed) {
            let Ok((n, from)) = down.recv_from(&mut buf) else {
                continue;
            };
            let up = ups.entry(from).or_insert_with(|| {
                let s = UdpSocket::bind("0.0.0.0:0").unwrap();
                s.connect(upstream).unwrap();
                s.set_read_timeout(Some(Duration::from_millis(200)))
                    .unwrap();
                let s = Arc::new(s);
                let (s2, down2, tx2, r2, send2) = (
                    s.clone(),
                    down.clone(),
                    tx.clone(),
                    radio.clone(),
                    send.clone(),
                );
                std::thread::spawn(move || {
                    let mut b = vec![0u8; 65_536];
                    while !r2.stop.load(Ordering::Relaxed) {
                        if let Ok(n) = s2.recv(&mut b) {
                            r2.bytes_down.fetch_add(n as u64, Ordering::Relaxed);
                            r2.datagrams_down.fetch_add(1, Ordering::Relaxed);
                            send2(&tx2, &r2, &down2, Some(from), &b[..n]);
                        }
                    }
                });
                s
            });
            send(&tx, &radio, up, None, &buf[..n]);
        }
    });
}

/// A zenoh_probe.py process in a namespace.
struct Probe {
    child: Child,
    stdin: ChildStdin,
    stdout: BufReader<ChildStdout>,
    name: &'static str,
}

impl Probe {
    fn start(ns: &str, name: &'static str, log_dir: &Path) -> Probe {
        let log = std::fs::File::create(log_dir.join(format!("{name}.log"))).unwrap();
        let mut child = Command::new("ip")
            .args(["netns", "exec", ns, "python3"])
            .arg(manifest().join("tests/zenoh_probe.py"))
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(log)
            .spawn()
            .expect("start the probe");
        let stdin = child.stdin.take().unwrap();
        let stdout = BufReader::new(child.stdout.take().unwrap());
        Probe {
            child,
            stdin,
            stdout,
            name,
        }
    }

    /// Send a request; the answer (`ok` false carries `error`).
    fn rq(&mut self, r: Value) -> Value {
        writeln!(self.stdin, "{r}").unwrap();
        self.stdin.flush().unwrap();
        let mut line = String::new();
        self.stdout.read_line(&mut line).unwrap();
        serde_json::from_str(&line)
            .unwrap_or_else(|e| panic!("{}: {e} in {line:?} for {r}", self.name))
    }

    /// Send a request that must succeed.
    fn ok(&mut self, r: Value) -> Value {
        let a = self.rq(r.clone());
        assert_eq!(a["ok"], true, "{}: {r} -> {a}", self.name);
        a
    }
}

impl Drop for Probe {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The shipped configuration `name` with `/etc/uavnav/` replaced by `side_dir` and
/// `/run/uavnav/` (the local Unix socket) by `side_dir/run`, written to
/// `side_dir/zenoh/name`.
fn render(name: &str, side_dir: &Path) -> PathBuf {
    let t = std::fs::read_to_string(manifest().join("zenoh").join(name)).unwrap();
    let t = t.replace("/etc/uavnav/", &format!("{}/", side_dir.display()));
    let t = t.replace("/run/uavnav/", &format!("{}/run/", side_dir.display()));
    let d = side_dir.join("zenoh");
    std::fs::create_dir_all(&d).unwrap();
    let p = d.join(name);
    std::fs::write(&p, t).unwrap();
    p
}

fn read_line0(p: &Path) -> String {
    std::fs::read_to_string(p)
        .unwrap()
        .lines()
        .next()
        .unwrap()
        .to_string()
}

/// Samples per second of `key` in a probe's counts between two reports.
fn rate(a: &Value, b: &Value, key: &str) -> f64 {
    let n = |v: &Value| v["counts"][key].as_f64().unwrap_or(0.0);
    (n(b) - n(a)) / (b["now_s"].as_f64().unwrap() - a["now_s"].as_f64().unwrap())
}

fn wait_until(what: &str, timeout: Duration, log_dir: &Path, mut f: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !f() {
        if t0.elapsed() > timeout {
            testkit::dump_logs(log_dir);
            panic!("timed out after {timeout:?} waiting for {what}");
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// Largest gap (s) between consecutive times inside [t0, t1], counting the window's edges.
fn largest_gap(times: &[f64], t0: f64, t1: f64) -> f64 {
    let mut prev = t0;
    let mut gap: f64 = 0.0;
    for &t in times.iter().filter(|&&t| t >= t0 && t <= t1) {
        gap = gap.max(t - prev);
        prev = t;
    }
    gap.max(t1 - prev)
}

fn candump_times(p: &Path) -> Vec<f64> {
    std::fs::read_to_string(p)
        .unwrap_or_default()
        .lines()
        .filter_map(|l| l.strip_prefix('(')?.split(')').next()?.parse().ok())
        .collect()
}

/// The test's directory, deleted at the end unless the test fails: then it stays (its
/// path is printed) with the logs, the recording and the candump of the run.
struct KeepOnPanic(tempfile::TempDir);

impl KeepOnPanic {
    fn path(&self) -> &Path {
        self.0.path()
    }
}

impl Drop for KeepOnPanic {
    fn drop(&mut self) {
        if std::thread::panicking() {
            self.0.disable_cleanup(true);
            eprintln!(
                "two_hosts: failed; files and logs kept in {}",
                self.0.path().display()
            );
        }
    }
}

#[test]
fn two_hosts_one_radio() {
    if !can_run() {
        return;
    }
    let t_start = Instant::now();
    let tmp = KeepOnPanic(tempfile::tempdir().unwrap());
    let dir = tmp.path();
    let logs = dir.join("logs");
    std::fs::create_dir_all(&logs).unwrap();
    eprintln!("two_hosts: files and logs in {}", dir.display());

    // Certificates and logins as a user makes them (default address 10.10.0.1), and a
    // rogue CA's set for the negatives.
    let script = manifest().join("scripts/make-certs.sh");
    sh(
        "sh",
        &[
            script.to_str().unwrap(),
            dir.join("secrets").to_str().unwrap(),
        ],
    );
    sh(
        "sh",
        &[
            script.to_str().unwrap(),
            dir.join("rogue").to_str().unwrap(),
        ],
    );
    let air = dir.join("secrets/aircraft");
    let gnd = dir.join("secrets/ground");
    // A CA-signed server certificate for another name: what an impostor with a stolen
    // CA-signed certificate would present as "the aircraft".
    let imp = dir.join("impostor");
    std::fs::create_dir_all(&imp).unwrap();
    let (ca_pem, ca_key) = (air.join("tls/ca.pem"), dir.join("secrets/ca.key"));
    let ip = |p: &Path| p.display().to_string();
    sh(
        "openssl",
        &[
            "req",
            "-newkey",
            "ec",
            "-pkeyopt",
            "ec_paramgen_curve:prime256v1",
            "-nodes",
            "-subj",
            "/CN=uavnav-impostor",
            "-keyout",
            &ip(&imp.join("imp.key")),
            "-out",
            &ip(&imp.join("imp.csr")),
        ],
    );
    std::fs::write(
        imp.join("ext"),
        "subjectAltName=DNS:uavnav-impostor\nextendedKeyUsage=serverAuth\n",
    )
    .unwrap();
    sh(
        "openssl",
        &[
            "x509",
            "-req",
            "-in",
            &ip(&imp.join("imp.csr")),
            "-CA",
            &ip(&ca_pem),
            "-CAkey",
            &ip(&ca_key),
            "-CAcreateserial",
            "-days",
            "1",
            "-extfile",
            &ip(&imp.join("ext")),
            "-out",
            &ip(&imp.join("imp.pem")),
        ],
    );

    let a_router = render("aircraft-router.json5", &air);
    let a_client = render("aircraft-client.json5", &air);
    let g_router = render("ground-router.json5", &gnd);
    let g_client = render("ground-client.json5", &gnd);
    let a_login = air.join("local-login");
    let g_login = gnd.join("local-login");
    let radio_login = gnd.join("radio-login");

    let ns = Netns::new();
    let radio = Arc::new(Radio::default());
    spawn_radio(
        ns.radio.clone(),
        format!("{RADIO_GROUND_IP}:7450").parse().unwrap(),
        format!("{AIRCRAFT_IP}:7450").parse().unwrap(),
        radio.clone(),
    );

    // Processes: `ip netns exec NS program…` (ip execs the program: same pid).
    let mut procs = testkit::Procs::new();
    let router = manifest().join("scripts/uavnav-router");
    let bin = |n: &str| testkit::zenoh_bin(n).unwrap_or_else(|e| panic!("{e}"));
    let spawn = |procs: &mut testkit::Procs, name: &str, ns: &str, exe: &Path, args: &[String]| {
        let mut v: Vec<String> = vec!["netns".into(), "exec".into(), ns.into(), ip(exe)];
        v.extend(args.iter().cloned());
        procs.spawn(name, Path::new("ip"), &v, &logs);
    };
    let s = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>();
    let air_bus = |extra: &[&str]| {
        let mut v = s(extra);
        v.extend(s(&[
            "--vehicle",
            VEHICLE,
            "--mode",
            "client",
            "--zenoh-config",
            &ip(&a_client),
            "--zenoh-login",
            &ip(&a_login),
        ]));
        v
    };
    let gnd_bus = |extra: &[&str]| {
        let mut v = s(extra);
        v.extend(s(&[
            "--vehicle",
            VEHICLE,
            "--mode",
            "client",
            "--zenoh-config",
            &ip(&g_client),
            "--zenoh-login",
            &ip(&g_login),
        ]));
        v
    };

    spawn(&mut procs, "air-router", &ns.air, &router, &[ip(&a_router)]);
    spawn(
        &mut procs,
        "gnd-router",
        &ns.ground,
        &router,
        &[ip(&g_router), "--login".into(), ip(&radio_login)],
    );
    wait_until("both routers", Duration::from_secs(20), &logs, || {
        ["air-router", "gnd-router"].iter().all(|n| {
            std::fs::read_to_string(logs.join(format!("{n}.log")))
                .is_ok_and(|t| t.contains("listening on"))
        })
    });

    // RS-232 console on a pty; the test reads its NMEA sentences.
    let pty = nix::pty::openpty(None, None).unwrap();
    let tty = nix::unistd::ttyname(&pty.slave).unwrap();
    let nmea_times = Arc::new(Mutex::new(Vec::<f64>::new()));
    {
        let m = std::fs::File::from(pty.master.try_clone().unwrap());
        let t = nmea_times.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(m).split(b'\n').map_while(Result::ok) {
                if line.first() == Some(&b'$') {
                    t.lock().unwrap().push(now_s());
                }
            }
        });
    }
    let can_log = dir.join("can.log");
    let ekf = bin("ekf-worker");
    spawn(
        &mut procs,
        "sensors",
        &ns.air,
        &bin("sensor-publisher"),
        &air_bus(&[
            "--source",
            "sim:circuit",
            "--imu-rate",
            "200",
            "--duration",
            "600",
        ]),
    );
    spawn(
        &mut procs,
        "thesis",
        &ns.air,
        &ekf,
        &air_bus(&["run", "--variant", "thesis", "--id", "thesis"]),
    );
    spawn(
        &mut procs,
        "eskf",
        &ns.air,
        &ekf,
        &air_bus(&["run", "--variant", "eskf", "--id", "eskf"]),
    );
    spawn(&mut procs, "selector", &ns.air, &ekf, &air_bus(&["select"]));
    spawn(
        &mut procs,
        "can-gateway",
        &ns.air,
        &bin("can-gateway"),
        &air_bus(&["--candump", &ip(&can_log)]),
    );
    spawn(
        &mut procs,
        "rs232-console",
        &ns.air,
        &bin("rs232-console"),
        &air_bus(&["--port", &tty.display().to_string(), "--nmea", "5"]),
    );
    let ground_bin = bin("uavnav-ground");
    let mcap = dir.join("flight.mcap");
    spawn(
        &mut procs,
        "monitor",
        &ns.ground,
        &ground_bin,
        &gnd_bus(&[
            "monitor",
            "--http",
            "127.0.0.1:8080",
            "--command-code",
            CODE,
        ]),
    );
    spawn(
        &mut procs,
        "recorder",
        &ns.ground,
        &ground_bin,
        &gnd_bus(&[
            "record",
            "--keys",
            &format!("uavnav/{VEHICLE}/**"),
            "--out",
            &ip(&mcap),
        ]),
    );

    let mut ap = Probe::start(&ns.air, "air-probe", &logs);
    let mut gp = Probe::start(&ns.ground, "gnd-probe", &logs);
    let a_login_s = read_line0(&a_login);
    let g_login_s = read_line0(&g_login);
    let opened =
        ap.ok(json!({"op": "open", "name": "local", "config": a_client, "login": a_login_s}));
    let aircraft_zid = opened["routers"][0]
        .as_str()
        .expect("aircraft router zid")
        .to_string();
    ap.ok(json!({"op": "sub", "name": "all", "session": "local", "key": format!("uavnav/{VEHICLE}/**")}));
    gp.ok(json!({"op": "open", "name": "tool", "config": g_client, "login": g_login_s}));
    gp.ok(json!({"op": "sub", "name": "all", "session": "tool", "key": format!("uavnav/{VEHICLE}/**")}));

    let sel_key = format!("uavnav/{VEHICLE}/nav/selected");
    wait_until(
        "nav/selected on the ground",
        Duration::from_secs(90),
        &logs,
        || {
            gp.ok(json!({"op": "count", "name": "all"}))["counts"][&sel_key]
                .as_u64()
                .unwrap_or(0)
                > 20
        },
    );
    eprintln!(
        "two_hosts: nav/selected reaches the ground after {:.1} s",
        t_start.elapsed().as_secs_f64()
    );

    // 1. Budgets: each key its own rate on the ground, full rate on the aircraft.
    let (a0, g0) = (
        ap.ok(json!({"op": "count", "name": "all"})),
        gp.ok(json!({"op": "count", "name": "all"})),
    );
    let (r0, t0) = (radio.down(), Instant::now());
    std::thread::sleep(Duration::from_secs(6));
    let (a1, g1) = (
        ap.ok(json!({"op": "count", "name": "all"})),
        gp.ok(json!({"op": "count", "name": "all"})),
    );
    let (r1, dt) = (radio.down(), t0.elapsed().as_secs_f64());
    eprintln!(
        "two_hosts: the radio carries {:.0} B/s in {:.0} datagrams/s towards the ground",
        (r1.0 - r0.0) as f64 / dt,
        (r1.1 - r0.1) as f64 / dt
    );
    let k = |s: &str| format!("uavnav/{VEHICLE}/{s}");
    let budgets = [
        ("nav/selected", SELECTED_BUDGET_HZ),
        ("nav/thesis", 5.0),
        ("nav/eskf", 5.0),
        ("raw/imu", 10.0),
        ("raw/baro", 5.0),
        ("raw/mag", 5.0),
        ("health/sensors", 2.0),
        ("health/thesis", 2.0),
        ("health/eskf", 2.0),
        ("health/selector", 2.0),
        ("health/can-gateway", 2.0),
        ("health/rs232-console", 2.0),
    ];
    for (key, budget) in budgets {
        let (on_air, on_gnd) = (rate(&a0, &a1, &k(key)), rate(&g0, &g1, &k(key)));
        eprintln!("two_hosts: {key:<22} aircraft {on_air:7.1} Hz  ground {on_gnd:5.2} Hz (budget {budget})");
        assert!(
            on_air > budget * 1.5,
            "{key}: the aircraft itself runs at {on_air:.1} Hz"
        );
        assert!(
            on_gnd >= 0.75 * budget && on_gnd <= 1.1 * budget,
            "{key}: the ground gets {on_gnd:.2} Hz, its budget is {budget} Hz"
        );
    }
    // Sources at or below their budget: the ground gets (nearly) all of them.
    for (key, budget) in [
        ("raw/gnss", 10.0),
        ("status/sensors", 2.0),
        ("status/can-gateway", 2.0),
        ("sim/truth", 5.0),
    ] {
        let (on_air, on_gnd) = (rate(&a0, &a1, &k(key)), rate(&g0, &g1, &k(key)));
        eprintln!("two_hosts: {key:<22} aircraft {on_air:7.1} Hz  ground {on_gnd:5.2} Hz (budget {budget})");
        assert!(
            on_gnd >= 0.4 * on_air.min(budget) && on_gnd <= 1.1 * budget,
            "{key}: {on_gnd:.2} Hz on the ground"
        );
    }
    let mon_state = |gp: &mut Probe| -> Value {
        let r =
            gp.ok(json!({"op": "http", "method": "GET", "url": "http://127.0.0.1:8080/api/state"}));
        serde_json::from_str(r["body"].as_str().unwrap()).unwrap()
    };
    let sel_clear = rate(&g0, &g1, &sel_key);
    let st = mon_state(&mut gp);
    let est_ids: Vec<&str> = st["estimators"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|e| e["id"].as_str())
        .collect();
    assert!(
        est_ids.contains(&"thesis") && est_ids.contains(&"eskf"),
        "monitor: {st}"
    );
    let mon_rate = st["selected"]["stream"]["rate_hz"].as_f64().unwrap_or(0.0);
    eprintln!("two_hosts: the ground monitor shows nav/selected at {mon_rate:.1} Hz");

    // 2. Security.
    security(
        &mut ap,
        &mut gp,
        dir,
        &g_router,
        &radio_login,
        &aircraft_zid,
        &a_client,
        &g_client,
        &ns,
    );

    // 3. A selection from the ground monitor.
    let http = |gp: &mut Probe, path: &str, body: Value| -> u64 {
        let r = gp.ok(
            json!({"op": "http", "method": "POST", "url": format!("http://127.0.0.1:8080{path}"),
            "body": body.to_string()}),
        );
        r["status"].as_u64().unwrap()
    };
    assert_eq!(
        http(
            &mut gp,
            "/api/cmd",
            json!({"cmd": "select", "id": "thesis"})
        ),
        403,
        "locked monitor"
    );
    assert_eq!(
        http(&mut gp, "/api/unlock", json!({"code": "0000"})),
        403,
        "wrong code"
    );
    assert_eq!(
        http(&mut gp, "/api/unlock", json!({"code": CODE})),
        200,
        "unlock"
    );
    assert_eq!(
        http(
            &mut gp,
            "/api/cmd",
            json!({"cmd": "select", "id": "thesis"})
        ),
        200,
        "select thesis"
    );
    wait_until(
        "thesis selected by hand, seen on the ground",
        Duration::from_secs(10),
        &logs,
        || {
            let st = mon_state(&mut gp);
            st["selected"]["id"] == "thesis" && st["selected"]["manual"] == true
        },
    );
    assert_eq!(
        http(&mut gp, "/api/cmd", json!({"cmd": "select", "id": null})),
        200,
        "automatic"
    );
    wait_until(
        "automatic selection again",
        Duration::from_secs(10),
        &logs,
        || mon_state(&mut gp)["selected"]["manual"] == false,
    );
    eprintln!(
        "two_hosts: selection from the ground: ok; refused while locked and with a wrong code"
    );

    // 4. The radio is cut for 30 s.
    let sel_before = gp.ok(json!({"op": "count", "name": "all"}))["counts"][&sel_key]
        .as_u64()
        .unwrap();
    let cut_at = now_s();
    radio.cut.store(true, Ordering::Relaxed);
    std::thread::sleep(Duration::from_secs(28));
    let st = mon_state(&mut gp);
    let age_ms = st["selected"]["stream"]["age_ms"].as_f64().unwrap_or(0.0);
    eprintln!(
        "two_hosts: 28 s into the cut the ground monitor reports nav/selected {:.1} s old",
        age_ms / 1e3
    );
    assert!(
        age_ms > 25_000.0,
        "the monitor must report the stale stream: {}",
        st["selected"]
    );
    std::thread::sleep(Duration::from_secs(2));
    radio.cut.store(false, Ordering::Relaxed);
    let restored_at = now_s();
    let restored = Instant::now();
    wait_until(
        "the ground to reconnect by itself",
        Duration::from_secs(30),
        &logs,
        || {
            gp.ok(json!({"op": "count", "name": "all"}))["counts"][&sel_key]
                .as_u64()
                .unwrap()
                > sel_before + 10
        },
    );
    let reconnect_s = restored.elapsed().as_secs_f64();
    eprintln!("two_hosts: the ground gets nav/selected again {reconnect_s:.1} s after the radio came back");
    // The aircraft never noticed: CAN frames and NMEA sentences went on through the cut.
    let can = candump_times(&can_log);
    let can_gap = largest_gap(&can, cut_at, restored_at);
    let can_during = can
        .iter()
        .filter(|&&t| t >= cut_at && t <= restored_at)
        .count();
    let nmea_gap = largest_gap(&nmea_times.lock().unwrap(), cut_at, restored_at);
    eprintln!("two_hosts: during the cut: {can_during} CAN frames, largest gap {:.0} ms; NMEA largest gap {:.0} ms",
        can_gap * 1e3, nmea_gap * 1e3);
    assert!(
        can_gap < 0.25,
        "CAN output paused {can_gap:.3} s during the cut"
    );
    assert!(
        nmea_gap < 0.6,
        "NMEA output paused {nmea_gap:.3} s during the cut"
    );
    let a_sel = ap.ok(json!({"op": "count", "name": "all"}));
    let a_sel_gap = a_sel["max_gap_s"][&sel_key].as_f64().unwrap();
    assert!(
        a_sel_gap < 0.25,
        "nav/selected on the aircraft paused {a_sel_gap:.3} s"
    );
    let mon_age = mon_state(&mut gp)["selected"]["stream"]["age_ms"]
        .as_f64()
        .unwrap_or(1e9);
    assert!(
        mon_age < 2000.0,
        "the monitor is current again: age {mon_age} ms"
    );

    // 5. 20 % loss and 300 ms delay each way.
    radio.loss_per_mille.store(200, Ordering::Relaxed);
    radio.delay_ms.store(300, Ordering::Relaxed);
    std::thread::sleep(Duration::from_secs(3));
    let l0 = gp.ok(json!({"op": "count", "name": "all"}));
    let (r0, t0, u0) = (radio.down(), Instant::now(), now_s());
    std::thread::sleep(Duration::from_secs(LOSSY_WINDOW_S));
    let l1 = gp.ok(json!({"op": "count", "name": "all"}));
    let (r1, dt, u1) = (radio.down(), t0.elapsed().as_secs_f64(), now_s());
    // nav/selected published in the window (Zenoh timestamps: the wall clock, which both
    // namespaces share) and received by the ground, after a drain
    // as long as the age bound below: what a loss-recovery stall at the window's end
    // held up is counted too (arrivals in the window were 0.75 × the budget once in CI
    // for such a stall, and over 1.0 × in the next window).
    std::thread::sleep(Duration::from_secs(LOSSY_AGE_MAX_S));
    let delivered = gp.ok(json!({"op": "published", "name": "all", "key": sel_key,
        "from_unix_s": u0, "to_unix_s": u1}))["n"]
        .as_f64()
        .unwrap();
    let lossy = delivered / (u1 - u0);
    let arrived = rate(&l0, &l1, &sel_key);
    eprintln!(
        "two_hosts: with 20 % loss and 300 ms delay: nav/selected {lossy:.2} Hz on the ground \
         (published in the window; {arrived:.2} Hz arrived in it; {sel_clear:.2} Hz over the clear \
         radio, budget {SELECTED_BUDGET_HZ}); the radio offered {:.0} B/s in \
         {:.0} datagrams/s towards the ground",
        (r1.0 - r0.0) as f64 / dt,
        (r1.1 - r0.1) as f64 / dt
    );
    for key in ["nav/thesis", "raw/imu", "health/sensors", "status/sensors"] {
        eprintln!(
            "two_hosts:   lossy {key:<16} {:.2} Hz on the ground",
            rate(&l0, &l1, &k(key))
        );
    }
    // The age of nav/selected on the ground: arrival minus the publisher's timestamp
    // (one clock: both namespaces share the host's), last and worst in the window.
    let age = |c: &Value, i: usize| c["age_s"][&sel_key][i].as_f64().unwrap_or(f64::NAN);
    eprintln!(
        "two_hosts: nav/selected age on the ground: clear {:.0} ms (worst {:.0} ms), lossy {:.0} \
         ms (worst {:.0} ms)",
        age(&g1, 0) * 1e3,
        age(&g1, 1) * 1e3,
        age(&l1, 0) * 1e3,
        age(&l1, 1) * 1e3
    );
    // The budget holds under loss: nav/selected goes first (real-time priority on the
    // radio), and its 5 Hz fit the few packets per round trip that QUIC's congestion
    // window allows at 20 % loss while the rest thins out. Counted by publication time
    // (above), not by arrival: a loss-recovery stall (up to ~5 s: a lost retransmission
    // doubles QUIC's probe timeout) only delays. Arrivals over 30 s windows read
    // 0.88–1.06 × the budget in earlier sessions and 0.75 × once in CI (a stall at the
    // window's end); at 10 Hz the same link gave 0.64×. The age bound catches a backlog
    // that grows (it would reach the window's length).
    if lossy < 0.8 * SELECTED_BUDGET_HZ {
        // The routers' session lines and the processes' last lines, for the CI log.
        testkit::dump_logs(&logs);
    }
    assert!(
        lossy >= 0.8 * SELECTED_BUDGET_HZ,
        "nav/selected at {lossy:.2} Hz over the lossy radio, budget {SELECTED_BUDGET_HZ} Hz"
    );
    assert!(
        age(&l1, 1) < LOSSY_AGE_MAX_S as f64,
        "nav/selected up to {:.2} s old on the ground over the lossy radio",
        age(&l1, 1)
    );
    radio.loss_per_mille.store(0, Ordering::Relaxed);
    radio.delay_ms.store(0, Ordering::Relaxed);

    if let Some((name, st)) = procs.exited() {
        testkit::dump_logs(&logs);
        panic!("{name} ended during the test: {st}");
    }

    // The recording shows the gap (python mcap reads it after a clean stop).
    procs.signal("recorder", testkit::Signal::SIGINT);
    let _ = procs.wait_exit("recorder", Duration::from_secs(10));
    let out = Command::new("python3")
        .args(["-c", "import sys, mcap.reader as r\n\
t=[m.log_time/1e9 for _,c,m in r.make_reader(open(sys.argv[1],'rb')).iter_messages() if c.topic==sys.argv[2]]\n\
t.sort(); print(len(t), max(b-a for a,b in zip(t,t[1:])))"])
        .arg(&mcap)
        .arg(&sel_key)
        .output()
        .unwrap();
    let txt = String::from_utf8_lossy(&out.stdout);
    let mut it = txt.split_whitespace();
    let (n, gap): (usize, f64) = (
        it.next().unwrap().parse().unwrap(),
        it.next().unwrap().parse().unwrap(),
    );
    eprintln!("two_hosts: the recording has {n} nav/selected samples, largest gap {gap:.1} s");
    assert!(
        gap >= 29.0 && gap < 30.0 + reconnect_s + 2.0,
        "recorded gap {gap:.1} s"
    );

    radio.stop.store(true, Ordering::Relaxed);
    eprintln!(
        "two_hosts: done in {:.0} s",
        t_start.elapsed().as_secs_f64()
    );
}

/// Overrides that make the ground router's configuration (its shipped TLS settings) a
/// client dialling `to`.
fn radio_client(to: &str) -> Value {
    json!({"mode": "\"client\"", "listen/endpoints": "[]",
           "connect/endpoints": format!("[\"{to}\"]")})
}

#[allow(clippy::too_many_arguments)]
fn security(
    ap: &mut Probe,
    gp: &mut Probe,
    dir: &Path,
    g_router: &Path,
    radio_login: &Path,
    aircraft_zid: &str,
    a_client: &Path,
    g_client: &Path,
    ns: &Netns,
) {
    let radio_ep = format!("quic/{RADIO_GROUND_IP}:7450");
    let login = read_line0(radio_login);
    let rogue = dir.join("rogue/ground/tls");
    let with = |extra: &[(&str, String)]| -> Value {
        let mut v = radio_client(&radio_ep);
        for (k, x) in extra {
            v[*k] = json!(x);
        }
        v
    };
    // (name, login, overrides, should connect)
    let cases: Vec<(&str, String, Value, bool)> = vec![
        (
            "the shipped ground settings",
            login.clone(),
            with(&[]),
            true,
        ),
        ("a wrong password", "ground:wrong".into(), with(&[]), false),
        (
            "no ground certificate",
            login.clone(),
            with(&[
                ("transport/link/tls/enable_mtls", "false".into()),
                ("transport/link/tls/connect_certificate", "null".into()),
                ("transport/link/tls/connect_private_key", "null".into()),
            ]),
            false,
        ),
        (
            "TLS without mTLS",
            login.clone(),
            with(&[("transport/link/tls/enable_mtls", "false".into())]),
            false,
        ),
        (
            "a rogue CA's ground certificate",
            login.clone(),
            with(&[
                (
                    "transport/link/tls/connect_certificate",
                    json!(rogue.join("ground.pem")).to_string(),
                ),
                (
                    "transport/link/tls/connect_private_key",
                    json!(rogue.join("ground.key")).to_string(),
                ),
            ]),
            false,
        ),
    ];
    for (i, (what, login, set, expect)) in cases.into_iter().enumerate() {
        let name = format!("radio{i}");
        let a = gp.rq(
            json!({"op": "open", "name": name, "config": g_router, "login": login, "set": set}),
        );
        let up = a["ok"] == true
            && a["routers"]
                .as_array()
                .is_some_and(|r| r.iter().any(|z| z == aircraft_zid));
        eprintln!(
            "two_hosts: security: radio link with {what}: {}",
            if up { "up" } else { "refused" }
        );
        assert_eq!(up, expect, "radio link with {what}: {a}");
        if a["ok"] == true {
            gp.ok(json!({"op": "close", "name": name}));
        }
    }

    // The aircraft's name is verified: an impostor with a CA-signed server certificate
    // for another name is refused, and accepted only when the check is turned off.
    let imp = dir.join("impostor");
    gp.ok(json!({"op": "open", "name": "impostor", "config": g_router, "set": {
        "mode": "\"peer\"", "connect/endpoints": "[]", "listen/endpoints": "[\"quic/127.0.0.1:7451\"]",
        "transport/link/tls/listen_certificate": json!(imp.join("imp.pem")).to_string(),
        "transport/link/tls/listen_private_key": json!(imp.join("imp.key")).to_string(),
        // it knows the ground's login (whoever stole a certificate may know that too)
        "transport/auth/usrpwd/dictionary_file": json!(dir.join("secrets/aircraft/zenoh-users.txt")).to_string()}}));
    for (verify, expect) in [("true", false), ("false", true)] {
        let mut set = radio_client("quic/127.0.0.1:7451");
        set["transport/link/tls/verify_name_on_connect"] = json!(verify);
        let a = gp.rq(
            json!({"op": "open", "name": "dial", "config": g_router, "login": login, "set": set}),
        );
        let up = a["ok"] == true;
        eprintln!(
            "two_hosts: security: impostor aircraft, verify_name_on_connect {verify}: {}",
            if up { "accepted" } else { "refused" }
        );
        assert_eq!(
            up, expect,
            "impostor with verify_name_on_connect {verify}: {a}"
        );
        if up {
            gp.ok(json!({"op": "close", "name": "dial"}));
        }
    }
    gp.ok(json!({"op": "close", "name": "impostor"}));

    // Logins where each side's local processes connect (the aircraft's Unix socket, the
    // ground's loopback TCP).
    let a_login = read_line0(&dir.join("secrets/aircraft/local-login"));
    let g_login = read_line0(&dir.join("secrets/ground/local-login"));
    for (p, cfg, good, side) in [
        (&mut *ap, a_client, &a_login, "aircraft"),
        (&mut *gp, g_client, &g_login, "ground"),
    ] {
        for (login, expect) in [
            (None, false),
            (Some("local:wrong".to_string()), false),
            (Some(good.clone()), true),
        ] {
            let mut r = json!({"op": "open", "name": "login", "config": cfg});
            if let Some(l) = &login {
                r["login"] = json!(l);
            }
            let a = p.rq(r);
            assert_eq!(
                a["ok"] == true,
                expect,
                "{side} loopback login {:?}: {a}",
                login.as_deref().map(|l| l.split(':').next())
            );
            if a["ok"] == true {
                p.ok(json!({"op": "close", "name": "login"}));
            }
        }
    }
    eprintln!("two_hosts: security: the aircraft's Unix socket and the ground's loopback: no login and a wrong password refused, the right one accepted");

    // The TCP listener is loopback only: from the radio's side the aircraft's port is shut,
    // while its QUIC port answers (the radio link is up through it).
    let tcp_refused = {
        let ns = ns.radio.clone();
        std::thread::spawn(move || {
            enter_netns(&ns);
            std::net::TcpStream::connect_timeout(
                &format!("{AIRCRAFT_IP}:7447").parse().unwrap(),
                Duration::from_secs(2),
            )
            .is_err()
        })
        .join()
        .unwrap()
    };
    assert!(
        tcp_refused,
        "the aircraft's TCP port answers on {AIRCRAFT_IP}"
    );

    // Access control through the real ground router.
    let v = VEHICLE;
    ap.ok(json!({"op": "sub", "name": "vib", "session": "local", "key": format!("uavnav/{v}/raw/vibration")}));
    std::thread::sleep(Duration::from_millis(300));
    gp.ok(json!({"op": "put", "session": "tool", "key": format!("uavnav/{v}/raw/vibration"), "n": 30}));
    std::thread::sleep(Duration::from_millis(500));
    let from_ground = ap.ok(json!({"op": "count", "name": "vib"}))["counts"]
        .as_object()
        .unwrap()
        .len();
    ap.ok(json!({"op": "open", "name": "local2", "config": a_client, "login": a_login}));
    ap.ok(json!({"op": "put", "session": "local2", "key": format!("uavnav/{v}/raw/vibration"), "n": 30}));
    std::thread::sleep(Duration::from_millis(500));
    let from_local = ap.ok(json!({"op": "count", "name": "vib"}))["counts"]
        [format!("uavnav/{v}/raw/vibration")]
    .as_u64()
    .unwrap_or(0);
    eprintln!("two_hosts: security: 30 puts: {from_ground} keys from the ground arrived, {from_local} samples from a local process");
    assert_eq!(from_ground, 0, "ground puts arrived on the aircraft");
    assert_eq!(from_local, 30, "local puts");

    // Queries: the ground's commands are answered, other keys' queryables are not.
    let status = gp.ok(
        json!({"op": "get", "session": "tool", "key": format!("uavnav/{v}/cmd/selector/status")}),
    );
    assert_eq!(
        status["replies"].as_array().unwrap().len(),
        1,
        "selector status from the ground: {status}"
    );
    ap.ok(json!({"op": "queryable", "name": "secret", "session": "local2", "key": format!("uavnav/{v}/status/secret"), "reply": "secret"}));
    std::thread::sleep(Duration::from_millis(300));
    let g = gp.ok(json!({"op": "get", "session": "tool", "key": format!("uavnav/{v}/status/secret"), "timeout_s": 1.0}));
    let l = ap.ok(json!({"op": "get", "session": "local", "key": format!("uavnav/{v}/status/secret"), "timeout_s": 1.0}));
    assert_eq!(
        g["replies"].as_array().unwrap().len(),
        0,
        "non-command queryable from the ground: {g}"
    );
    assert_eq!(
        l["replies"].as_array().unwrap().len(),
        1,
        "the same queryable locally: {l}"
    );

    // A fake command handler on the ground is not reached from the aircraft; a local one is.
    gp.ok(json!({"op": "queryable", "name": "fake", "session": "tool", "key": format!("uavnav/{v}/cmd/fake/status"), "reply": "fake"}));
    std::thread::sleep(Duration::from_millis(300));
    let l = ap.ok(json!({"op": "get", "session": "local", "key": format!("uavnav/{v}/cmd/fake/status"), "timeout_s": 1.0}));
    assert_eq!(
        l["replies"].as_array().unwrap().len(),
        0,
        "the ground's fake handler answered: {l}"
    );
    gp.ok(json!({"op": "undeclare", "name": "fake"}));
    ap.ok(json!({"op": "queryable", "name": "fake-local", "session": "local2", "key": format!("uavnav/{v}/cmd/fake/status"), "reply": "local"}));
    std::thread::sleep(Duration::from_millis(300));
    let l = ap.ok(json!({"op": "get", "session": "local", "key": format!("uavnav/{v}/cmd/fake/status"), "timeout_s": 1.0}));
    assert_eq!(
        l["replies"].as_array().unwrap().len(),
        1,
        "a local handler: {l}"
    );
    ap.ok(json!({"op": "undeclare", "name": "fake-local"}));

    // A fake liveliness token from the ground is not seen on the aircraft; a local one is,
    // and the aircraft's tokens are seen on the ground.
    gp.ok(json!({"op": "token", "name": "tok", "session": "tool", "key": format!("uavnav/{v}/alive/fake-ground")}));
    ap.ok(json!({"op": "token", "name": "tok", "session": "local2", "key": format!("uavnav/{v}/alive/probe-local")}));
    std::thread::sleep(Duration::from_millis(500));
    let l = ap.ok(json!({"op": "lget", "session": "local", "key": format!("uavnav/{v}/alive/*")}));
    let g = gp.ok(json!({"op": "lget", "session": "tool", "key": format!("uavnav/{v}/alive/*")}));
    let has = |x: &Value, n: &str| {
        x["keys"]
            .as_array()
            .unwrap()
            .iter()
            .any(|k| k.as_str().is_some_and(|k| k.ends_with(n)))
    };
    assert!(
        !has(&l, "/fake-ground"),
        "the ground's token reached the aircraft: {l}"
    );
    assert!(
        has(&l, "/probe-local") && has(&l, "/selector"),
        "local tokens: {l}"
    );
    assert!(
        has(&g, "/selector") && has(&g, "/probe-local"),
        "the aircraft's tokens on the ground: {g}"
    );

    // The aircraft router's admin space: answered locally, invisible from the ground.
    let adm = format!("@/{aircraft_zid}/**");
    let l = ap.ok(json!({"op": "get", "session": "local", "key": adm, "timeout_s": 1.0}));
    let g = gp.ok(json!({"op": "get", "session": "tool", "key": adm, "timeout_s": 1.0}));
    let n = |x: &Value| {
        x["replies"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|r| r["ok"] == true)
            .count()
    };
    eprintln!(
        "two_hosts: security: aircraft admin space: {} replies locally, {} from the ground",
        n(&l),
        n(&g)
    );
    assert!(n(&l) > 0, "local admin space query: {l}");
    assert_eq!(n(&g), 0, "the aircraft's admin space from the ground: {g}");
    ap.ok(json!({"op": "close", "name": "local2"}));
}
