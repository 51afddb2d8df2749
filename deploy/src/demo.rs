//! The one-command demo: the whole pipeline on loopback, a status line per second and a
//! summary.
//!
//! [`demo_launch`] describes the processes (simulator or replay → `sensor-publisher` →
//! two `ekf-worker run` (thesis, eskf) → `ekf-worker select` → `can-gateway` to a
//! candump log and `rs232-console` on a pseudo-terminal, the last two when their
//! binaries are installed). Every process is a Zenoh peer connecting to the launcher's
//! own session, which listens on a Unix socket (`unixsock-stream/…`, the lighter
//! transport of the latency bench) for them and on `tcp/127.0.0.1:<port>` for outside
//! tools; no router is needed.
//! [`Monitor`] follows `nav/selected` and the simulator's ground truth.
//!
//! With `firmware = "qemu"` the demo runs the sensor board itself: `qemu-system-arm -M
//! netduinoplus2` with the firmware's hardware-in-the-loop image ([`firmware_image`]),
//! fed with the simulated flight's raw device words (`sensor-publisher simulate
//! --raw-out`), and `sensor-publisher --source ibl:tcp:…` reading the board's IBL
//! output ([`QEMU_BOARD`]).

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::time::Instant;

use common::msg::{SelectedNav, SolutionStatus};
use serde::Deserialize;

use crate::launch::{locate, LaunchFile, ProcessSpec, Restart};

/// What the demo runs.
#[derive(Debug, Clone)]
pub struct DemoOptions {
    /// Length of the run, s.
    pub duration_s: f64,
    /// Replay file instead of the simulator.
    pub replay: Option<PathBuf>,
    /// Emulated sensor board instead of the simulator: `HOST:PORT` of a running one (IBL
    /// over TCP), or [`QEMU_BOARD`] to start QEMU with the firmware image and feed it
    /// the simulated flight `scenario`.
    pub firmware: Option<String>,
    /// Simulator scenario.
    pub scenario: String,
    /// Simulator IMU rate, Hz.
    pub imu_rate_hz: f64,
    /// Vehicle name.
    pub vehicle: String,
    /// Estimator variants to run, `(variant, id)`.
    pub workers: Vec<(String, String)>,
    /// Replay / simulator speed factor.
    pub speed: f64,
    /// Calibration file the sensor publisher applies (see [`prepare_calibration`]).
    pub calibration: Option<PathBuf>,
    /// Magnetic declination (degrees east) given to the `eskf` workers
    /// (`mag_declination_deg`; see [`site_declination_deg`]).
    pub mag_declination_deg: Option<f64>,
}

impl Default for DemoOptions {
    fn default() -> Self {
        Self {
            duration_s: 120.0,
            replay: None,
            firmware: None,
            scenario: "circuit".into(),
            imu_rate_hz: 200.0,
            vehicle: "demo".into(),
            workers: vec![
                ("thesis".into(), "thesis".into()),
                ("eskf".into(), "eskf".into()),
            ],
            speed: 1.0,
            calibration: None,
            mag_declination_deg: None,
        }
    }
}

/// The calibration of the simulated unit, shipped with the demo: made by the calibration
/// tools on the simulator's own calibration runs (the commands are in the file's
/// header), checked against the simulator's true sensor errors by
/// `sensor-publisher/tests/demo_calibration.rs`.
pub const SIM_UNIT_CALIBRATION: &str = include_str!("../calibration/sim-unit.toml");

/// What the demo did about the sensors' calibration.
#[derive(Debug, Clone, PartialEq)]
pub enum DemoCalibration {
    /// The simulated unit's shipped calibration file, written to this path and applied
    /// by the sensor publisher (`--calibration`).
    Shipped(PathBuf),
    /// Not applied, and why.
    NotApplied(String),
}

impl DemoCalibration {
    /// One line for the demo's output.
    pub fn describe(&self) -> String {
        match self {
            Self::Shipped(p) => format!(
                "calibration: the simulated unit's shipped calibration file \
                 (deploy/calibration/sim-unit.toml, made with `sensor-publisher calibrate \
                 accel|gyro|mag` on the simulator's calibration scenarios), copied to {} and \
                 applied by sensor-publisher --calibration",
                p.display()
            ),
            Self::NotApplied(why) => format!("calibration: none applied — {why}"),
        }
    }
}

/// Write the simulated unit's calibration into `log_dir` when the demo's sensors are the
/// simulated unit (simulator, or the emulated board fed with the simulator's raw words,
/// whose flash holds no calibration table), and say what was done. A replay file or an
/// external board is another unit: its samples are used as they come.
pub fn prepare_calibration(o: &DemoOptions, log_dir: &Path) -> DemoCalibration {
    if o.replay.is_some() {
        return DemoCalibration::NotApplied(
            "a replay file is another unit's recording, used as recorded".into(),
        );
    }
    if o.firmware.as_deref().is_some_and(|f| f != QEMU_BOARD) {
        return DemoCalibration::NotApplied(
            "an external sensor board applies its own calibration table".into(),
        );
    }
    let p = log_dir.join("sim-unit-calibration.toml");
    match std::fs::write(&p, SIM_UNIT_CALIBRATION) {
        Ok(()) => DemoCalibration::Shipped(p),
        Err(e) => DemoCalibration::NotApplied(format!("cannot write {}: {e}", p.display())),
    }
}

/// The declination of the simulated Earth field at the scenario's site when the demo's
/// sensors are the simulator (directly or through the emulated board), as a user sets
/// the declination of the site; `None` for a replay or an external board, or an unknown
/// scenario (the estimators then start with their default).
pub fn site_declination_deg(o: &DemoOptions) -> Option<f64> {
    if o.replay.is_some() || o.firmware.as_deref().is_some_and(|f| f != QEMU_BOARD) {
        return None;
    }
    let kind = sensor_publisher::sim::ScenarioKind::from_name(&o.scenario)?;
    let sim =
        sensor_publisher::sim::Simulation::new(sensor_publisher::sim::ScenarioConfig::new(kind, 1))
            .ok()?;
    let d = sim.mag_declination_deg();
    d.is_finite().then_some(d)
}

/// `firmware` value that makes the demo start the emulated board itself.
pub const QEMU_BOARD: &str = "qemu";

/// Receiver latency of the simulator's GNSS (`sensors.gnss.latency_s`): the board stamps
/// a fix when its last byte arrives, so the eskf workers take this off.
const SIM_GNSS_LATENCY_S: f64 = 0.1;

/// The command that builds the hardware-in-the-loop image where [`firmware_image`]
/// looks for it.
pub const FIRMWARE_BUILD: &str = "CARGO_TARGET_DIR=target/hil cargo build -p firmware --release \
     --target thumbv7em-none-eabihf --features board,hil --bin board";

/// The firmware's hardware-in-the-loop image (ELF) for QEMU: `UAVNAV_FIRMWARE_ELF`, else
/// `hil/thumbv7em-none-eabihf/release/board` in the cargo target directory this program
/// runs from (where [`FIRMWARE_BUILD`], `firmware/qemu/run-hil.sh` and the firmware's
/// QEMU tests put it; the real-board image in `target/thumbv7em-none-eabihf` would wait
/// for clocks QEMU does not model, so it is not taken).
pub fn firmware_image() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("UAVNAV_FIRMWARE_ELF") {
        let p = PathBuf::from(p);
        return p.is_file().then_some(p);
    }
    let exe = std::env::current_exe().ok()?;
    // target/<profile>/uavnav → target/hil/…
    let p = exe
        .parent()?
        .parent()?
        .join("hil/thumbv7em-none-eabihf/release/board");
    p.is_file().then_some(p)
}

/// Why the demo cannot run as asked (the emulated board needs `qemu-system-arm`, `bash`
/// and the firmware image), or `Ok` when it can.
pub fn preflight(o: &DemoOptions) -> Result<(), String> {
    if o.firmware.as_deref() != Some(QEMU_BOARD) {
        return Ok(());
    }
    if locate("qemu-system-arm").is_none() {
        return Err(
            "--firmware qemu needs qemu-system-arm (apt-get install qemu-system-arm)".into(),
        );
    }
    if locate("bash").is_none() {
        return Err("--firmware qemu needs bash to feed the board".into());
    }
    if firmware_image().is_none() {
        return Err(format!(
            "--firmware qemu: no firmware image; build it with `{FIRMWARE_BUILD}` \
             (or set UAVNAV_FIRMWARE_ELF)"
        ));
    }
    Ok(())
}

fn free_loopback_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .unwrap_or(0)
}

/// Feeds the board: writes the flight's raw device words as the firmware's HIL record
/// stream ($4), then, once QEMU listens on the board's HIL port ($5) (it does after the
/// IBL reader has connected) and the board has sent READY (0x06) there, sends a pace
/// record (type 6, real time on: the board holds each record until its time on its own
/// clock) and the stream. $1 sensor-publisher,
/// $2 scenario, $3 duration, s.
const FEED_SCRIPT: &str = r#"set -e
"$1" simulate --scenario "$2" --duration "$3" --imu-rate 1000 --truth-rate 0 --out /dev/null --raw-out "$4"
until exec 3<>"/dev/tcp/127.0.0.1/$5"; do sleep 0.2; done 2>/dev/null
# The board announces READY (0x06) once its receiver is on; QEMU drops earlier bytes.
until LC_ALL=C IFS= read -r -N 1 -t 300 -u 3 b && [ "$b" = $'\x06' ]; do
  [ -n "$b" ] || { echo "no READY from the board within 300 s" >&2; exit 1; }
done
echo "feeding $(wc -c < "$4") bytes of raw device words to 127.0.0.1:$5, paced by the board" >&2
printf '\xa5\x5a\x06\x01\x01\x08\x15' >&3
cat "$4" >&3
exec 3>&-
echo "feed complete" >&2
"#;

/// The emulated board and its feeder; returns the processes and the IBL endpoint.
fn qemu_board(o: &DemoOptions, log_dir: &Path) -> (Vec<ProcessSpec>, String) {
    let (ibl, hil) = (free_loopback_port(), free_loopback_port());
    // Without an image the board process names the missing file in its log
    // ([`preflight`] catches this before launch).
    let elf = firmware_image()
        .unwrap_or_else(|| PathBuf::from("target/hil/thumbv7em-none-eabihf/release/board"));
    let board = proc(
        "board",
        "qemu-system-arm",
        [
            "-M",
            "netduinoplus2",
            "-nographic",
            "-monitor",
            "none",
            "-kernel",
            &elf.display().to_string(),
            // USART1 = IBL out: the board starts once its reader is connected.
            "-serial",
            &format!("tcp:127.0.0.1:{ibl},server=on,wait=on"),
            // USART2 = HIL records in.
            "-serial",
            &format!("tcp:127.0.0.1:{hil},server=on,wait=off"),
        ]
        .map(String::from)
        .to_vec(),
        Restart::Never,
    );
    let publisher = locate("sensor-publisher").map_or_else(
        || "sensor-publisher".to_string(),
        |p| p.display().to_string(),
    );
    let feed = proc(
        "board-feed",
        "bash",
        vec![
            "-c".into(),
            FEED_SCRIPT.into(),
            "board-feed".into(),
            publisher,
            o.scenario.clone(),
            format!("{}", o.duration_s + 5.0),
            log_dir.join("flight.hil").display().to_string(),
            hil.to_string(),
        ],
        Restart::Never,
    );
    (vec![board, feed], format!("127.0.0.1:{ibl}"))
}

fn proc(name: &str, command: &str, args: Vec<String>, restart: Restart) -> ProcessSpec {
    ProcessSpec {
        name: name.into(),
        command: command.into(),
        args,
        restart,
        restart_delay_ms: 500,
        max_restarts: 5,
        start_after_ms: 0,
        env: [("RUST_LOG".to_string(), "info,zenoh=warn".to_string())]
            .into_iter()
            .collect(),
    }
}

/// The process set of the demo; `hub` is the launcher's endpoint, `console_tty` the
/// pseudo-terminal for the RS-232 console (if any), `log_dir` for the candump log.
pub fn demo_launch(
    o: &DemoOptions,
    hub: &str,
    console_tty: Option<&Path>,
    log_dir: &Path,
) -> LaunchFile {
    let bus = |extra: &[&str]| -> Vec<String> {
        let mut v: Vec<String> = extra.iter().map(|s| s.to_string()).collect();
        v.extend(["--vehicle", &o.vehicle, "--connect", hub].map(String::from));
        v
    };
    let mut procs = Vec::new();
    let qemu = o.firmware.as_deref() == Some(QEMU_BOARD);
    let gnss_delay = format!("gnss_delay_s={SIM_GNSS_LATENCY_S}");
    let declination = o
        .mag_declination_deg
        .map(|d| format!("mag_declination_deg={d:.2}"));
    for (variant, id) in &o.workers {
        let mut args = vec!["run", "--variant", variant, "--id", id];
        if qemu && variant == "eskf" {
            args.extend(["--param", &gnss_delay]);
        }
        if variant == "eskf" {
            if let Some(d) = &declination {
                args.extend(["--param", d]);
            }
        }
        procs.push(proc(
            &format!("worker-{id}"),
            "ekf-worker",
            bus(&args),
            Restart::OnFailure,
        ));
    }
    procs.push(proc(
        "selector",
        "ekf-worker",
        bus(&["select"]),
        Restart::OnFailure,
    ));
    if locate("can-gateway").is_some() {
        let can = log_dir.join("can.log");
        procs.push(proc(
            "can-gateway",
            "can-gateway",
            bus(&["--candump", &can.display().to_string()]),
            Restart::OnFailure,
        ));
    }
    if let (Some(tty), Some(_)) = (console_tty, locate("rs232-console")) {
        procs.push(proc(
            "rs232-console",
            "rs232-console",
            bus(&["--port", &tty.display().to_string(), "--nmea", "1"]),
            Restart::OnFailure,
        ));
    }
    let source = if let Some(r) = &o.replay {
        format!("replay:{}", r.display())
    } else if qemu {
        let (board, ibl) = qemu_board(o, log_dir);
        procs.extend(board);
        format!("ibl:tcp:{ibl}")
    } else if let Some(f) = &o.firmware {
        format!("ibl:tcp:{f}")
    } else {
        format!("sim:{}", o.scenario)
    };
    let dur = format!("{}", o.duration_s + 5.0);
    let rate = format!("{}", o.imu_rate_hz);
    let speed = format!("{}", o.speed);
    let mut sp = bus(&[
        "--source",
        &source,
        "--duration",
        &dur,
        "--imu-rate",
        &rate,
        "--speed",
        &speed,
        "--start-delay-ms",
        "2000",
    ]);
    if let Some(c) = &o.calibration {
        sp.extend(["--calibration".to_string(), c.display().to_string()]);
    }
    let mut sensors = proc("sensors", "sensor-publisher", sp, Restart::Never);
    // Publish after every consumer is up.
    sensors.start_after_ms = 500;
    procs.push(sensors);
    LaunchFile {
        log_dir: Some(log_dir.to_path_buf()),
        processes: procs,
    }
}

/// Ground truth as `sensor-publisher` publishes it on `sim/truth`.
#[derive(Debug, Clone, Copy, Deserialize)]
pub struct Truth {
    /// Sensor time, µs.
    pub t_us: u64,
    /// Latitude, degrees.
    pub lat_deg: Option<f64>,
    /// Longitude, degrees.
    pub lon_deg: Option<f64>,
    /// Height, m.
    pub h_m: Option<f64>,
    /// Roll, degrees.
    pub roll_deg: Option<f64>,
    /// Pitch, degrees.
    pub pitch_deg: Option<f64>,
    /// Yaw, degrees.
    pub yaw_deg: Option<f64>,
}

/// Errors of one solution against truth.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct NavError {
    /// Horizontal position, m.
    pub horiz_m: f64,
    /// Height, m.
    pub vert_m: f64,
    /// Max of |roll|, |pitch| errors, degrees.
    pub tilt_deg: f64,
    /// Heading, degrees (wrapped to ±180); `None` while the solution does not flag its
    /// heading valid (not yet aligned), so an unaligned heading is not scored.
    pub heading_deg: Option<f64>,
}

fn wrap180(d: f64) -> f64 {
    (d + 180.0).rem_euclid(360.0) - 180.0
}

/// Error of `n` against `t` (flat-Earth local approximation, fine at these distances).
pub fn nav_error(n: &common::msg::NavState, t: &Truth) -> Option<NavError> {
    let (lat, lon, h) = (t.lat_deg?, t.lon_deg?, t.h_m?);
    let r = 6_371_000.0;
    let dn = (n.lat_deg - lat).to_radians() * r;
    let de = (n.lon_deg - lon).to_radians() * r * lat.to_radians().cos();
    Some(NavError {
        horiz_m: dn.hypot(de),
        vert_m: (n.height_m - h).abs(),
        tilt_deg: f64::max(
            (n.roll_deg - t.roll_deg?).abs(),
            (n.pitch_deg - t.pitch_deg?).abs(),
        ),
        heading_deg: n
            .flags
            .has(common::msg::NavFlags::HEADING_VALID)
            .then(|| t.yaw_deg.map(|y| wrap180(n.yaw_deg - y).abs()))
            .flatten(),
    })
}

#[derive(Debug, Default, Clone, Copy)]
struct Acc {
    n: u64,
    n_heading: u64,
    sum2: [f64; 4],
    max: [f64; 4],
}

impl Acc {
    fn add(&mut self, e: &NavError) {
        let v = [e.horiz_m, e.vert_m, e.tilt_deg];
        self.n += 1;
        for ((s2, m), x) in self.sum2.iter_mut().zip(self.max.iter_mut()).zip(v) {
            *s2 += x * x;
            *m = m.max(x);
        }
        if let Some(h) = e.heading_deg {
            self.n_heading += 1;
            self.sum2[3] += h * h;
            self.max[3] = self.max[3].max(h);
        }
    }
    fn rms(&self) -> [f64; 4] {
        let n = self.n.max(1) as f64;
        let nh = self.n_heading.max(1) as f64;
        [
            (self.sum2[0] / n).sqrt(),
            (self.sum2[1] / n).sqrt(),
            (self.sum2[2] / n).sqrt(),
            (self.sum2[3] / nh).sqrt(),
        ]
    }
}

/// Follows `nav/selected` and the truth; produces the status lines and the summary.
#[derive(Debug)]
pub struct Monitor {
    start: Instant,
    last: Option<(Instant, SelectedNav)>,
    recent: VecDeque<SelectedNav>,
    /// Samples received on `nav/selected`.
    pub received: u64,
    /// Largest interval between two `nav/selected` samples, s (after the first).
    pub max_gap_s: f64,
    switches: Vec<(f64, String, String)>,
    last_err: Option<NavError>,
    acc: Acc,
    truth_seen: u64,
    sources: std::collections::BTreeMap<String, u64>,
}

impl Default for Monitor {
    fn default() -> Self {
        Self::new(Instant::now())
    }
}

impl Monitor {
    /// A monitor whose clock starts at `start`.
    pub fn new(start: Instant) -> Self {
        Self {
            start,
            last: None,
            recent: VecDeque::new(),
            received: 0,
            max_gap_s: 0.0,
            switches: Vec::new(),
            last_err: None,
            acc: Acc::default(),
            truth_seen: 0,
            sources: Default::default(),
        }
    }

    /// A `nav/selected` sample arrived at `at`.
    pub fn on_selected(&mut self, at: Instant, s: SelectedNav) {
        self.received += 1;
        *self
            .sources
            .entry(s.nav.estimator_id.as_str().to_string())
            .or_default() += 1;
        if let Some((t, prev)) = &self.last {
            self.max_gap_s = self.max_gap_s.max(at.duration_since(*t).as_secs_f64());
            if prev.nav.estimator_id != s.nav.estimator_id {
                self.switches.push((
                    at.duration_since(self.start).as_secs_f64(),
                    prev.nav.estimator_id.as_str().to_string(),
                    format!("{} ({:?})", s.nav.estimator_id, s.reason),
                ));
            }
        }
        self.recent.push_back(s.clone());
        if self.recent.len() > 2000 {
            self.recent.pop_front();
        }
        self.last = Some((at, s));
    }

    /// A truth sample arrived: compare with the selected solution nearest in time.
    pub fn on_truth(&mut self, t: Truth) {
        self.truth_seen += 1;
        let best = self
            .recent
            .iter()
            .min_by_key(|s| s.nav.t_us.abs_diff(t.t_us));
        if let Some(s) = best {
            if s.nav.t_us.abs_diff(t.t_us) <= 20_000 && s.nav.status >= SolutionStatus::Degraded {
                if let Some(e) = nav_error(&s.nav, &t) {
                    self.last_err = Some(e);
                    self.acc.add(&e);
                }
            }
        }
    }

    /// Id of the estimator the last `nav/selected` sample came from.
    pub fn selected_id(&self) -> Option<String> {
        self.last
            .as_ref()
            .map(|(_, s)| s.nav.estimator_id.as_str().to_string())
    }

    /// The one-line status.
    pub fn status_line(&self, now: Instant) -> String {
        let el = now.duration_since(self.start).as_secs_f64();
        let Some((at, s)) = &self.last else {
            return format!("[{el:6.1} s] waiting for nav/selected …");
        };
        let n = &s.nav;
        let age = now.duration_since(*at).as_secs_f64() * 1e3;
        let mut line = format!(
            "[{el:6.1} s] {:<8} {:<8?} sw {:>2} | roll {:>6.1}° pitch {:>5.1}° hdg {:>5.1}° | {:>10.6} {:>10.6} h {:>7.1} m | age {:>4.0} ms",
            n.estimator_id.as_str(),
            n.status,
            s.switches,
            n.roll_deg,
            n.pitch_deg,
            n.yaw_deg,
            n.lat_deg,
            n.lon_deg,
            n.height_m,
            age
        );
        if let Some(e) = &self.last_err {
            line += &format!(
                " | err pos {:.1} m alt {:.1} m att {:.2}° hdg {}",
                e.horiz_m,
                e.vert_m,
                e.tilt_deg,
                e.heading_deg
                    .map_or("not aligned".to_string(), |h| format!("{h:.2}°"))
            );
        }
        line
    }

    /// The final summary.
    pub fn summary(&self, now: Instant) -> String {
        let el = now.duration_since(self.start).as_secs_f64();
        let mut s = String::new();
        s += &format!("run time {el:.1} s; nav/selected samples {}", self.received);
        if el > 0.0 {
            s += &format!(" ({:.0} Hz)", self.received as f64 / el);
        }
        s += &format!("; largest gap {:.1} ms\n", self.max_gap_s * 1e3);
        s += "samples by source:";
        for (k, v) in &self.sources {
            s += &format!(" {k} {v}");
        }
        s += "\n";
        if self.switches.is_empty() {
            s += "switches: none\n";
        }
        for (t, from, to) in &self.switches {
            s += &format!("switch at {t:.2} s: {from} -> {to}\n");
        }
        if self.acc.n > 0 {
            let r = self.acc.rms();
            let m = self.acc.max;
            s += &format!(
                "errors vs truth over {} points: horizontal RMS {:.2} m (max {:.2}), height RMS {:.2} m (max {:.2}), tilt RMS {:.2}° (max {:.2}), heading RMS {:.2}° (max {:.2}) over the {} points with a valid heading\n",
                self.acc.n, r[0], m[0], r[1], m[1], r[2], m[2], r[3], m[3], self.acc.n_heading
            );
        } else if self.truth_seen == 0 {
            s += "no ground truth on this source\n";
        } else {
            s += "no usable solution to compare with truth\n";
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::msg::{name, NavState};

    #[test]
    fn errors_and_gaps() {
        let t0 = Instant::now();
        let mut m = Monitor::new(t0);
        let nav = |id: &str, t_us: u64| SelectedNav {
            nav: NavState {
                t_us,
                estimator_id: name(id).unwrap(),
                status: SolutionStatus::Valid,
                lat_deg: 50.0,
                lon_deg: 14.0,
                height_m: 300.0,
                yaw_deg: 359.0,
                flags: common::msg::NavFlags(common::msg::NavFlags::HEADING_VALID),
                ..Default::default()
            },
            ..Default::default()
        };
        m.on_selected(t0, nav("a", 1000));
        m.on_selected(t0 + std::time::Duration::from_millis(30), nav("b", 6000));
        assert!((m.max_gap_s - 0.030).abs() < 1e-9);
        m.on_truth(Truth {
            t_us: 6000,
            lat_deg: Some(50.0 + (10.0 / 6_371_000f64).to_degrees()),
            lon_deg: Some(14.0),
            h_m: Some(302.0),
            roll_deg: Some(1.0),
            pitch_deg: Some(0.0),
            yaw_deg: Some(1.0),
        });
        let e = m.last_err.unwrap();
        assert!((e.horiz_m - 10.0).abs() < 1e-6);
        assert!((e.vert_m - 2.0).abs() < 1e-9);
        assert!((e.heading_deg.unwrap() - 2.0).abs() < 1e-9);
        assert!((e.tilt_deg - 1.0).abs() < 1e-9);
        let s = m.summary(t0 + std::time::Duration::from_secs(1));
        assert!(s.contains("switch at"), "{s}");
        assert!(s.contains("a -> b"), "{s}");
    }

    #[test]
    fn unaligned_heading_is_not_scored() {
        let t = Truth {
            t_us: 0,
            lat_deg: Some(50.0),
            lon_deg: Some(14.0),
            h_m: Some(300.0),
            roll_deg: Some(0.0),
            pitch_deg: Some(0.0),
            yaw_deg: Some(90.0),
        };
        let mut n = NavState {
            lat_deg: 50.0,
            lon_deg: 14.0,
            height_m: 300.0,
            yaw_deg: 10.0,
            ..Default::default()
        };
        assert_eq!(nav_error(&n, &t).unwrap().heading_deg, None);
        n.flags = common::msg::NavFlags(common::msg::NavFlags::HEADING_VALID);
        assert_eq!(nav_error(&n, &t).unwrap().heading_deg, Some(80.0));
    }

    #[test]
    fn demo_has_the_pipeline() {
        let f = demo_launch(
            &DemoOptions::default(),
            "tcp/127.0.0.1:1",
            None,
            Path::new("/tmp"),
        );
        let names: Vec<_> = f.processes.iter().map(|p| p.name.as_str()).collect();
        assert!(names.starts_with(&["worker-thesis", "worker-eskf", "selector"]));
        assert_eq!(*names.last().unwrap(), "sensors");
        let sensors = f.processes.last().unwrap();
        assert!(sensors.args.contains(&"sim:circuit".to_string()));
        assert!(sensors.args.contains(&"tcp/127.0.0.1:1".to_string()));
        assert!(!names.contains(&"board"));
    }

    #[test]
    fn simulated_unit_gets_its_calibration_other_sources_do_not() {
        let dir = std::env::temp_dir().join(format!("uavnav-demo-cal-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut o = DemoOptions::default();
        let c = prepare_calibration(&o, &dir);
        let DemoCalibration::Shipped(p) = &c else {
            panic!("{c:?}")
        };
        assert_eq!(std::fs::read_to_string(p).unwrap(), SIM_UNIT_CALIBRATION);
        assert!(c.describe().contains("shipped calibration file"));
        o.calibration = Some(p.clone());
        let f = demo_launch(&o, "tcp/127.0.0.1:1", None, &dir);
        let sensors = f.processes.last().unwrap();
        let i = sensors
            .args
            .iter()
            .position(|a| a == "--calibration")
            .unwrap();
        assert_eq!(sensors.args[i + 1], p.display().to_string());
        o.firmware = Some(QEMU_BOARD.into());
        assert!(matches!(
            prepare_calibration(&o, &dir),
            DemoCalibration::Shipped(_)
        ));
        o.firmware = Some("10.0.0.2:5000".into());
        assert!(matches!(
            prepare_calibration(&o, &dir),
            DemoCalibration::NotApplied(_)
        ));
        o.firmware = None;
        o.replay = Some("flight.csv".into());
        let c = prepare_calibration(&o, &dir);
        assert!(c.describe().starts_with("calibration: none applied"));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn qemu_board_is_started_fed_and_read() {
        let o = DemoOptions {
            firmware: Some(QEMU_BOARD.into()),
            scenario: "uav-survey".into(),
            duration_s: 30.0,
            ..Default::default()
        };
        let f = demo_launch(&o, "tcp/127.0.0.1:1", None, Path::new("/tmp/d"));
        let get = |n: &str| f.processes.iter().find(|p| p.name == n).unwrap();
        let board = get("board");
        assert_eq!(board.command, "qemu-system-arm");
        assert_eq!(board.restart, Restart::Never);
        let port_of = |arg: &str| -> u16 {
            let a = board.args.iter().find(|a| a.contains(arg)).unwrap();
            a.trim_start_matches("tcp:127.0.0.1:")
                .split(',')
                .next()
                .unwrap()
                .parse()
                .unwrap()
        };
        let (ibl, hil) = (port_of("wait=on"), port_of("wait=off"));
        assert_ne!(ibl, hil);
        let sensors = get("sensors");
        assert!(sensors.args.contains(&format!("ibl:tcp:127.0.0.1:{ibl}")));
        let feed = get("board-feed");
        assert_eq!(feed.command, "bash");
        assert!(feed.args.contains(&"uav-survey".to_string()));
        assert!(feed.args.contains(&"35".to_string()));
        assert!(feed.args.contains(&"/tmp/d/flight.hil".to_string()));
        assert_eq!(feed.args.last().unwrap(), &hil.to_string());
        // The eskf takes the receiver latency off the board's arrival time stamps.
        let eskf = get("worker-eskf");
        assert!(eskf.args.contains(&"gnss_delay_s=0.1".to_string()));
        assert!(!get("worker-thesis").args.iter().any(|a| a == "--param"));
    }
}
