//! The real-time driver: one thread owns the [`Gateway`] and the links, takes inputs from
//! a channel (stamped with their arrival time) and sends every message when it is due.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, TryRecvError};
use std::sync::Arc;
use std::time::{Duration, Instant};

use common::msg::{GnssFix, HealthState, SelectedNav};
use mavlink::dialects::ardupilotmega::MavMessage;
use serde::Serialize;

use crate::gateway::{Gateway, Kind, NavInput, Role, Stats};
use crate::link::{Link, LinkCounters};

/// An input.
// A GNSS fix is a fraction of a solution; boxing it too buys nothing at 10 Hz.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
pub enum Input {
    /// The selected solution (boxed: it is large).
    Selected(Box<SelectedNav>),
    /// A GNSS fix.
    Gnss(GnssFix),
}

/// Longest sleep between two link services.
pub const MAX_IDLE: Duration = Duration::from_millis(5);

/// One link in a [`HealthReport`].
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct LinkHealth {
    /// `gcs:udpout:…`.
    pub name: String,
    /// Open and able to send.
    pub up: bool,
    /// Counters.
    pub counters: LinkCounters,
}

/// The gateway's health (status topic, heartbeat).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct HealthReport {
    /// Overall: `Starting` before the first solution, `Failed` when the navigation is lost
    /// or no link is up, `Degraded` when stale, not `Valid` or a link is down.
    pub state: HealthState,
    /// Navigation input.
    pub nav: NavInput,
    /// Selected estimator.
    pub selected: Option<String>,
    /// Messages sent per kind.
    pub sent: Vec<(Kind, u64)>,
    /// Links.
    pub links: Vec<LinkHealth>,
    /// Gateway counters.
    pub gateway: Stats,
}

/// The driver.
pub struct Runner {
    /// The core.
    pub gw: Gateway,
    /// The links.
    pub links: Vec<Link>,
    epoch: Instant,
    out: Vec<(Role, MavMessage)>,
    valid: bool,
}

impl Runner {
    /// A driver whose gateway clock 0 is `epoch`.
    pub fn new(gw: Gateway, links: Vec<Link>, epoch: Instant) -> Self {
        Self {
            gw,
            links,
            epoch,
            out: Vec::new(),
            valid: false,
        }
    }

    fn us(&self, t: Instant) -> u64 {
        t.saturating_duration_since(self.epoch).as_micros() as u64
    }

    /// Feed an input that arrived at `at` (switch announcements are sent at once).
    pub fn input(&mut self, i: Input, at: Instant) {
        let t = self.us(at);
        match i {
            Input::Selected(s) => {
                self.valid = s.nav.status == common::msg::SolutionStatus::Valid;
                self.gw.on_selected(&s, t, &mut self.out)
            }
            Input::Gnss(g) => self.gw.on_gnss(&g, t),
        }
    }

    /// One cycle at `now`; returns the number of messages produced.
    pub fn step(&mut self, now: Instant) -> usize {
        let t = self.us(now);
        for l in &mut self.links {
            l.service();
        }
        self.gw.poll(t, &mut self.out);
        let (sys, comp) = (self.gw.config().system_id, self.gw.config().component_id);
        let n = self.out.len();
        for (role, m) in self.out.drain(..) {
            for l in &mut self.links {
                if role == Role::All || l.role == role {
                    l.send(sys, comp, &m);
                }
            }
        }
        n
    }

    /// The health at `now`.
    pub fn health(&self, _now: Instant) -> HealthReport {
        let links: Vec<LinkHealth> = self
            .links
            .iter()
            .map(|l| LinkHealth {
                name: l.name(),
                up: l.is_up(),
                counters: l.counters,
            })
            .collect();
        let up = links.iter().filter(|l| l.up).count();
        let nav = self.gw.nav_state();
        let state = match nav {
            NavInput::NoData => HealthState::Starting,
            NavInput::Lost => HealthState::Failed,
            _ if up == 0 => HealthState::Failed,
            NavInput::Stale => HealthState::Degraded,
            NavInput::Fresh if !self.valid || up < links.len() => HealthState::Degraded,
            NavInput::Fresh => HealthState::Ok,
        };
        HealthReport {
            state,
            nav,
            selected: self.gw.selected().map(String::from),
            sent: self.gw.sent(),
            links,
            gateway: self.gw.stats.clone(),
        }
    }

    fn idle(&self, now: Instant) -> Duration {
        let t = self.us(now);
        match self.gw.next_due_us() {
            Some(d) if d > t => Duration::from_micros(d - t).min(MAX_IDLE),
            Some(_) => Duration::ZERO,
            None => MAX_IDLE,
        }
    }

    /// Run until `stop` is set or the input channel closes and `linger` has passed;
    /// `sink` gets the health every `period`.
    pub fn run(
        &mut self,
        rx: Receiver<(Input, Instant)>,
        stop: Arc<AtomicBool>,
        linger: Duration,
        period: Duration,
        mut sink: impl FnMut(&HealthReport),
    ) {
        let mut closed_at: Option<Instant> = None;
        let mut next_health = Instant::now();
        while !stop.load(Ordering::Relaxed) {
            if closed_at.is_none() {
                loop {
                    match rx.try_recv() {
                        Ok((i, at)) => self.input(i, at),
                        Err(TryRecvError::Empty) => break,
                        Err(TryRecvError::Disconnected) => {
                            closed_at = Some(Instant::now());
                            break;
                        }
                    }
                }
            }
            let now = Instant::now();
            self.step(now);
            if now >= next_health {
                next_health = now + period;
                sink(&self.health(now));
            }
            if closed_at.is_some_and(|t| t.elapsed() >= linger) {
                break;
            }
            let wait = self.idle(Instant::now());
            if closed_at.is_some() {
                std::thread::sleep(wait);
                continue;
            }
            match rx.recv_timeout(wait) {
                Ok((i, at)) => self.input(i, at),
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => closed_at = Some(Instant::now()),
            }
        }
        sink(&self.health(Instant::now()));
    }
}
