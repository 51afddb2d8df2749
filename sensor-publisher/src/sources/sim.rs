//! `sim:SCENARIO`: the simulator as a source.

use super::{Event, Next, SimOptions, Source, SourceError, Timed, TruthJson};
use crate::sim::{self, SimEvent, Simulation};

/// The simulator, streaming.
pub struct SimSource {
    sim: Simulation,
    name: String,
}

impl SimSource {
    /// Scenario `name` with `opts`.
    pub fn new(name: &str, opts: &SimOptions) -> Result<Self, SourceError> {
        let mut cfg = sim::scenario(name, opts.seed)?;
        if let Some(d) = opts.duration_s {
            cfg = cfg.with_duration(d);
        }
        if let Some(r) = opts.imu_hz {
            cfg = cfg.with_imu_rate(r);
        }
        if let Some(u) = opts.utc_start {
            cfg.sensors.gnss.utc_start = u;
        }
        Ok(Self {
            sim: Simulation::new(cfg)?,
            name: name.into(),
        })
    }

    /// Start position of the run (lat, lon degrees; ellipsoidal height m).
    pub fn origin(&self) -> [f64; 3] {
        self.sim.origin()
    }
}

impl Source for SimSource {
    fn next_event(&mut self) -> Next {
        loop {
            let Some(ev) = self.sim.next() else {
                return Next::End;
            };
            let t_us = ev.t_us();
            let ev = match ev {
                SimEvent::Imu(s) => Event::Imu(s),
                SimEvent::Mag(s) => Event::Mag(s),
                SimEvent::Baro(s) => Event::Baro(s),
                SimEvent::Gnss { fix, .. } => Event::Gnss(fix),
                SimEvent::Truth(t) => Event::Truth(TruthJson::from(&t.to_replay())),
                SimEvent::Raw(_) => continue,
            };
            return Next::Event(Timed { t_us, ev });
        }
    }
    fn live(&self) -> bool {
        false
    }
    fn describe(&self) -> String {
        format!("simulator scenario `{}`", self.name)
    }
}
