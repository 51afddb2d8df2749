//! The real-time driver: one thread owns the [`Gateway`] and its back ends, takes inputs
//! from a channel (stamped with their arrival time), answers node services and transmits
//! at the scheduled times.

use crate::backend::{Backend, BackendStats};
use crate::gateway::{Gateway, InputState, Stats, BUS_LOAD_WARN};
use crate::params::Source;
use common::canaerospace::CanFrame;
use common::msg::{BaroSample, GnssFix, HealthState, LinkStats, NavState};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, TryRecvError};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// An input sample.
// Not boxed: a Box would cost an allocation per solution (and a GNSS fix is ~10 times a
// barometer sample); the samples travel in a bounded channel whose slots exist once.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
pub enum Input {
    /// Selected navigation state.
    Nav(NavState),
    /// GNSS fix.
    Gnss(GnssFix),
    /// Barometer sample.
    Baro(BaroSample),
}

/// Longest sleep between back-end polls (node-service answers are due within 100 ms;
/// a poll every 10 ms answers within ~10 ms, and the minor frames wake the thread every
/// 12.5 ms anyway). It was 2 ms: 500 wake-ups a second for nothing.
pub const MAX_IDLE: Duration = Duration::from_millis(10);

/// One back end in a [`HealthReport`].
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct BackendHealth {
    /// The back end's name (`slcan:/dev/ttyACM0`, `socketcan:can0`, `candump:FILE`).
    pub name: String,
    /// Open and writing (false: unplugged or down, frames dropped, re-open pending).
    pub up: bool,
    /// Its counters.
    pub stats: BackendStats,
}

/// The gateway's own health, as its heartbeat (`health/<node>`) and status
/// (`status/<node>`) report it.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct HealthReport {
    /// Overall state, see [`health_state`].
    pub state: HealthState,
    /// Selected navigation input.
    pub nav: InputState,
    /// GNSS input.
    pub gnss: InputState,
    /// Barometer input.
    pub baro: InputState,
    /// Estimator id of the latest navigation state.
    pub selected: Option<String>,
    /// Navigation identifiers stopped and emergency events being sent.
    pub nav_output_stopped: bool,
    /// Frames the gateway produced (schedule, node-service answers, emergency events).
    pub frames_sent: u64,
    /// Frames the back ends dropped (device down, write error), summed.
    pub frames_dropped: u64,
    /// Bus-side errors of every back end, summed (see [`BackendStats::bus_errors`]).
    pub bus_errors: u64,
    /// Estimated bus load of the schedule (1.0 = 100 %).
    pub bus_load: f64,
    /// Back ends.
    pub backends: Vec<BackendHealth>,
    /// Gateway counters.
    pub gateway: Stats,
}

/// Overall state from the inputs and back ends:
/// - `Starting`: no navigation state received yet;
/// - `Failed`: navigation identifiers stopped (solution lost or invalid past the
///   timeout), or no back end up;
/// - `Degraded`: navigation stale, degraded or invalid (not yet stopped), GNSS or
///   barometer stale or lost, a back end down, or the schedule above 80 % bus load;
/// - `Ok` otherwise.
pub fn health_state(
    nav: InputState,
    gnss: InputState,
    baro: InputState,
    nav_stopped: bool,
    backends_up: usize,
    backends: usize,
    bus_load: f64,
) -> HealthState {
    if nav == InputState::NoData {
        return HealthState::Starting;
    }
    if nav_stopped || nav == InputState::Lost || backends_up == 0 {
        return HealthState::Failed;
    }
    let aux_bad = |s: InputState| matches!(s, InputState::Stale | InputState::Lost);
    if nav != InputState::Fresh
        || aux_bad(gnss)
        || aux_bad(baro)
        || backends_up < backends
        || bus_load > BUS_LOAD_WARN
    {
        return HealthState::Degraded;
    }
    HealthState::Ok
}

impl HealthReport {
    /// Heartbeat link statistics of the CAN side: `frames_ok` = frames written by the
    /// back ends, `lost_frames` = frames dropped, `checksum_errors` = unparseable adapter
    /// output, `resyncs` = adapter error replies / error frames and unacknowledged
    /// commands, `reconnects` = re-opens after the first open, `bytes` = frames received
    /// from the bus.
    pub fn link_stats(&self) -> LinkStats {
        let mut l = LinkStats::default();
        for b in &self.backends {
            let s = &b.stats;
            l.bytes += s.received;
            l.frames_ok += s.sent;
            l.lost_frames += s.dropped;
            l.checksum_errors += s.garbage;
            l.resyncs += s.adapter_errors + s.ack_timeouts;
            l.reconnects += s.opens.saturating_sub(1) as u32;
        }
        l
    }
}

/// Called with the gateway's health every [`Runner::health_period`].
pub type HealthSink = Box<dyn FnMut(&HealthReport) + Send>;

/// The driver.
pub struct Runner {
    /// The gateway core.
    pub gw: Gateway,
    /// Back ends; every frame goes to all of them.
    pub backends: Vec<Box<dyn Backend>>,
    /// Period of the health sink's calls in [`Runner::run`].
    pub health_period: Duration,
    health_sink: Option<HealthSink>,
    epoch: Instant,
    out: Vec<CanFrame>,
    rx_frames: Vec<CanFrame>,
    last_load: f64,
}

impl Runner {
    /// A driver whose gateway clock 0 is `epoch`.
    pub fn new(gw: Gateway, backends: Vec<Box<dyn Backend>>, epoch: Instant) -> Self {
        // A step sends each scheduled identifier at most once, plus node-service answers
        // and the health frames: room for that from the start, so the steady state never
        // grows the buffer (tests/candump_alloc.rs).
        let frames_per_step = 2 * gw.schedule().len() + 32;
        let r = Self {
            gw,
            backends,
            health_period: Duration::from_millis(50),
            health_sink: None,
            epoch,
            out: Vec::with_capacity(frames_per_step),
            rx_frames: Vec::with_capacity(64),
            last_load: 0.0,
        };
        r.report_load();
        r
    }

    /// Report the health to `sink` every `period` while [`Runner::run`] runs.
    pub fn with_health(mut self, period: Duration, sink: HealthSink) -> Self {
        self.health_period = period;
        self.health_sink = Some(sink);
        self
    }

    /// The gateway's health at `now`.
    pub fn health(&self, now: Instant) -> HealthReport {
        let t = self.us(now);
        let g = &self.gw;
        let (nav, gnss, baro) = (
            g.input_state(Source::Nav, t),
            g.input_state(Source::Gnss, t),
            g.input_state(Source::Baro, t),
        );
        let backends: Vec<BackendHealth> = self
            .backends
            .iter()
            .map(|b| BackendHealth {
                name: b.name(),
                up: b.is_up(),
                stats: b.stats(),
            })
            .collect();
        let up = backends.iter().filter(|b| b.up).count();
        let load = g.bus_load().load;
        HealthReport {
            state: health_state(
                nav,
                gnss,
                baro,
                g.nav_output_stopped(),
                up,
                backends.len(),
                load,
            ),
            nav,
            gnss,
            baro,
            selected: g.selected_estimator().map(String::from),
            nav_output_stopped: g.nav_output_stopped(),
            frames_sent: g.stats.frames,
            frames_dropped: backends.iter().map(|b| b.stats.dropped).sum(),
            bus_errors: backends.iter().map(|b| b.stats.bus_errors()).sum(),
            bus_load: load,
            gateway: g.stats.clone(),
            backends,
        }
    }

    /// Gateway time of `t`, µs.
    pub fn us(&self, t: Instant) -> u64 {
        t.saturating_duration_since(self.epoch).as_micros() as u64
    }

    fn report_load(&self) {
        let l = self.gw.bus_load();
        let bitrate = self.gw.config().bitrate;
        if l.load > BUS_LOAD_WARN {
            tracing::warn!(
                "bus load {:.1} % at {} bit/s ({:.0} frames/s) exceeds 80 %",
                l.load * 100.0,
                bitrate,
                l.frames_per_s
            );
        } else {
            tracing::info!(
                "bus load {:.1} % at {} bit/s ({:.0} frames/s)",
                l.load * 100.0,
                bitrate,
                l.frames_per_s
            );
        }
    }

    /// Feed one input that arrived at `at`.
    pub fn input(&mut self, i: Input, at: Instant) {
        let t = self.us(at);
        match i {
            Input::Nav(n) => self.gw.on_nav(&n, t),
            Input::Gnss(g) => self.gw.on_gnss(&g, t),
            Input::Baro(b) => self.gw.on_baro(&b, t),
        }
    }

    /// One cycle at `now`: receive, answer, transmit. Returns the number of frames sent.
    pub fn step(&mut self, now: Instant) -> usize {
        let t = self.us(now);
        self.rx_frames.clear();
        for b in &mut self.backends {
            if let Err(e) = b.recv(&mut self.rx_frames) {
                tracing::debug!("{}: {e}", b.name());
            }
        }
        for f in &self.rx_frames {
            self.gw.on_frame(f, t, &mut self.out);
        }
        self.gw.poll(t, &mut self.out);
        let n = self.out.len();
        for b in &mut self.backends {
            for f in &self.out {
                if let Err(e) = b.send(f, t) {
                    tracing::trace!("{}: {e}", b.name());
                }
            }
            if n > 0 {
                let _ = b.flush();
            }
        }
        self.out.clear();
        let load = self.gw.bus_load().load;
        if load != self.last_load {
            if self.last_load != 0.0 {
                self.report_load();
            }
            self.last_load = load;
        }
        n
    }

    /// How long to wait after `now` before the next step.
    pub fn idle(&self, now: Instant) -> Duration {
        let t = self.us(now);
        match self.gw.next_due_us() {
            Some(d) if d > t => Duration::from_micros(d - t).min(MAX_IDLE),
            Some(_) => Duration::ZERO,
            None => MAX_IDLE,
        }
    }

    /// Run until `stop` is set or the input channel closes (then a last step and flush).
    /// Every step first takes the inputs that are waiting, so a frame always carries the
    /// newest sample that had arrived when it is written, even after the thread was held up.
    pub fn run(&mut self, rx: Receiver<(Input, Instant)>, stop: Arc<AtomicBool>) {
        let mut last_stats = Instant::now();
        let mut next_health = Instant::now();
        let mut open = true;
        while open && !stop.load(Ordering::Relaxed) {
            loop {
                match rx.try_recv() {
                    Ok((i, at)) => self.input(i, at),
                    Err(TryRecvError::Empty) => break,
                    Err(TryRecvError::Disconnected) => {
                        open = false;
                        break;
                    }
                }
            }
            let now = Instant::now();
            self.step(now);
            if now >= next_health && self.health_sink.is_some() {
                next_health = now + self.health_period;
                let h = self.health(now);
                if let Some(sink) = self.health_sink.as_mut() {
                    sink(&h);
                }
            }
            if !open {
                break;
            }
            // Sleep to the next due slot (or back-end poll) instead of waking on every
            // input: inputs wait in the channel with their arrival time and the next step
            // takes them first, so every frame still carries the newest sample, and the
            // thread wakes ~80 times a second instead of once per solution.
            let wait = self.idle(Instant::now());
            if !wait.is_zero() {
                std::thread::sleep(wait);
            }
            if last_stats.elapsed() > Duration::from_secs(10) {
                last_stats = Instant::now();
                tracing::info!(stats = ?self.gw.stats, "gateway");
                for b in &self.backends {
                    tracing::info!(stats = ?b.stats(), "{}", b.name());
                }
            }
        }
        self.step(Instant::now());
        for b in &mut self.backends {
            let _ = b.flush();
        }
        let h = self.health(Instant::now());
        if let Some(sink) = self.health_sink.as_mut() {
            sink(&h);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::{MemoryBackend, SlcanBackend, SlcanOptions};
    use crate::Config;
    use common::msg::{name, NavFlags, SolutionStatus};
    use InputState::*;

    fn nav(status: SolutionStatus) -> NavState {
        NavState {
            estimator_id: name("eskf-a").unwrap(),
            status,
            flags: NavFlags(0x1F),
            quat_nb: [1.0, 0.0, 0.0, 0.0],
            lat_deg: 48.0,
            lon_deg: 11.0,
            ..Default::default()
        }
    }

    #[test]
    fn health_state_rules() {
        let h = |n, g, b, stop, up, all, load| health_state(n, g, b, stop, up, all, load);
        assert_eq!(
            h(NoData, Fresh, Fresh, false, 1, 1, 0.1),
            HealthState::Starting
        );
        assert_eq!(h(Fresh, Fresh, Fresh, false, 2, 2, 0.1), HealthState::Ok);
        assert_eq!(h(Fresh, NoData, NoData, false, 1, 1, 0.1), HealthState::Ok);
        for (n, g, b, up, all, load) in [
            (Stale, Fresh, Fresh, 1, 1, 0.1),
            (Degraded, Fresh, Fresh, 1, 1, 0.1),
            (Invalid, Fresh, Fresh, 1, 1, 0.1),
            (Fresh, Lost, Fresh, 1, 1, 0.1),
            (Fresh, Fresh, Stale, 1, 1, 0.1),
            (Fresh, Fresh, Fresh, 1, 1, 0.9),
            (Fresh, Fresh, Fresh, 1, 2, 0.1),
        ] {
            assert_eq!(h(n, g, b, false, up, all, load), HealthState::Degraded);
        }
        assert_eq!(h(Lost, Fresh, Fresh, false, 1, 1, 0.1), HealthState::Failed);
        assert_eq!(
            h(Invalid, Fresh, Fresh, true, 1, 1, 0.1),
            HealthState::Failed
        );
        assert_eq!(
            h(Fresh, Fresh, Fresh, false, 0, 1, 0.1),
            HealthState::Failed
        );
    }

    #[test]
    fn health_report_follows_inputs_and_back_ends() {
        let epoch = Instant::now();
        let down = SlcanBackend::new(SlcanOptions::new(
            "/nonexistent/uavnav-tty",
            common::slcan::Bitrate::M1,
        ));
        let backends: Vec<Box<dyn Backend>> = vec![Box::new(MemoryBackend::default())];
        let mut r = Runner::new(Gateway::new(Config::default(), 0).unwrap(), backends, epoch);
        let at = |ms: u64| epoch + Duration::from_millis(ms);
        assert_eq!(r.health(at(0)).state, HealthState::Starting);
        r.input(Input::Nav(nav(SolutionStatus::Valid)), at(0));
        r.step(at(0));
        let h = r.health(at(10));
        assert_eq!((h.state, h.nav), (HealthState::Ok, Fresh));
        assert_eq!(h.selected.as_deref(), Some("eskf-a"));
        assert!(h.frames_sent > 0 && h.backends[0].up);
        assert_eq!(h.link_stats().frames_ok, h.frames_sent);
        // Stale after 100 ms, lost (and the ids stopped) after 1 s.
        r.step(at(150));
        let h = r.health(at(150));
        assert_eq!((h.state, h.nav), (HealthState::Degraded, Stale));
        r.step(at(1200));
        let h = r.health(at(1200));
        assert_eq!((h.state, h.nav), (HealthState::Failed, Lost));
        assert!(h.nav_output_stopped && h.gateway.emergencies == 1);
        // Fresh again, but aligning: degraded.
        r.input(Input::Nav(nav(SolutionStatus::Aligning)), at(1300));
        r.step(at(1300));
        let h = r.health(at(1300));
        assert_eq!((h.state, h.nav), (HealthState::Degraded, Degraded));
        assert!(!h.nav_output_stopped);
        // A back end that cannot open is reported down; with the memory one up the
        // gateway is degraded, with none up it has failed.
        r.input(Input::Nav(nav(SolutionStatus::Valid)), at(1400));
        r.backends.push(Box::new(down));
        r.step(at(1400));
        let h = r.health(at(1400));
        assert_eq!(h.state, HealthState::Degraded);
        assert!(!h.backends[1].up && h.backends[1].stats.dropped > 0);
        assert!(h.frames_dropped > 0);
        r.backends.remove(0);
        assert_eq!(r.health(at(1401)).state, HealthState::Failed);
        let json = serde_json::to_value(r.health(at(1401))).unwrap();
        assert_eq!(json["nav"], "fresh");
        assert_eq!(json["backends"][0]["up"], false);
    }
}
