//! Test rig: a Zenoh hub session, a synthetic sensor feed, and the real `ekf-worker`
//! binary as worker and selector processes.
#![allow(dead_code)]

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use common::bus::{Bus, BusArgs, Qos};
use common::keys::RawTopic;
use common::msg::{
    BaroSample, FixType, GnssFix, ImuBatch, ImuData, ImuSample, MagSample, SelectedNav,
};

/// One `nav/selected` sample as received.
#[derive(Debug, Clone)]
pub struct Seen {
    pub at: Instant,
    pub id: String,
    pub t_us: u64,
    pub switches: u32,
}

pub struct Rig {
    pub rt: tokio::runtime::Runtime,
    pub bus: Bus,
    pub hub: String,
    pub dir: tempfile::TempDir,
    pub procs: testkit::Procs,
    pub seen: Arc<Mutex<Vec<Seen>>>,
    stop: Arc<AtomicBool>,
    feeder: Option<JoinHandle<()>>,
    _sub: Vec<Box<dyn Send>>,
    pub vehicle: String,
}

pub fn exe() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_ekf-worker"))
}

impl Rig {
    /// Hub session, `nav/selected` recorder, and a sensor feed (IMU at `imu_hz`, GNSS
    /// 5 Hz, baro 25 Hz, mag 50 Hz, a level aircraft at rest).
    pub fn new(vehicle: &str, imu_hz: f64) -> Rig {
        Self::batched(vehicle, imu_hz, 1)
    }

    /// As [`Rig::new`], the IMU samples published `batch` at a time on `raw/imu_batch`
    /// (`batch` 1: one by one on `raw/imu`).
    pub fn batched(vehicle: &str, imu_hz: f64, batch: usize) -> Rig {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .unwrap();
        let hub = format!("tcp/127.0.0.1:{}", testkit::free_port());
        let bus = rt
            .block_on(Bus::open(&BusArgs {
                vehicle: vehicle.into(),
                listen: vec![hub.clone()],
                ..Default::default()
            }))
            .unwrap();
        let seen = Arc::new(Mutex::new(Vec::new()));
        let s2 = seen.clone();
        let (sub, _) = rt
            .block_on(
                bus.subscribe::<SelectedNav, _>(&bus.keys().nav_selected(), move |r| {
                    s2.lock().unwrap().push(Seen {
                        at: r.at,
                        id: r.msg.nav.estimator_id.as_str().to_string(),
                        t_us: r.msg.nav.t_us,
                        switches: r.msg.switches,
                    });
                }),
            )
            .unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let feeder = Some(Self::feeder(&rt, &bus, imu_hz, batch, stop.clone()));
        Rig {
            rt,
            bus,
            hub,
            dir: tempfile::tempdir().unwrap(),
            procs: testkit::Procs::new(),
            seen,
            stop,
            feeder,
            _sub: vec![Box::new(sub)],
            vehicle: vehicle.into(),
        }
    }

    fn feeder(
        rt: &tokio::runtime::Runtime,
        bus: &Bus,
        imu_hz: f64,
        batch: usize,
        stop: Arc<AtomicBool>,
    ) -> JoinHandle<()> {
        let k = bus.keys().clone();
        let imu = rt
            .block_on(bus.publisher::<ImuSample>(&k.raw(RawTopic::Imu), Qos::SENSOR))
            .unwrap();
        let imu_batch = rt
            .block_on(bus.publisher::<ImuBatch>(&k.raw(RawTopic::ImuBatch), Qos::SENSOR))
            .unwrap();
        let gnss = rt
            .block_on(bus.publisher::<GnssFix>(&k.raw(RawTopic::Gnss), Qos::SENSOR))
            .unwrap();
        let baro = rt
            .block_on(bus.publisher::<BaroSample>(&k.raw(RawTopic::Baro), Qos::SENSOR))
            .unwrap();
        let mag = rt
            .block_on(bus.publisher::<MagSample>(&k.raw(RawTopic::Mag), Qos::SENSOR))
            .unwrap();
        std::thread::spawn(move || {
            let t0 = Instant::now();
            let period = Duration::from_secs_f64(1.0 / imu_hz);
            let mut next = t0;
            let mut k: u64 = 0;
            let mut pending = ImuBatch::default();
            while !stop.load(Ordering::Relaxed) {
                let now = Instant::now();
                if next > now {
                    std::thread::sleep(next - now);
                }
                next += period;
                k += 1;
                let t_us = t0.elapsed().as_micros() as u64;
                let sample = ImuSample {
                    t_us,
                    data: ImuData::Rate {
                        gyro_rad_s: [0.0, 0.0, 0.0],
                        accel_mps2: [0.0, 0.0, -9.806],
                    },
                    temp_c: Some(25.0),
                    clip: Default::default(),
                };
                if batch <= 1 {
                    let _ = imu.put(&sample);
                } else {
                    let _ = pending.samples.push(sample);
                    if pending.samples.len() >= batch {
                        let _ = imu_batch.put(&pending);
                        pending.samples.clear();
                    }
                }
                let every = |hz: f64| k % ((imu_hz / hz).round().max(1.0) as u64) == 0;
                if every(50.0) {
                    let _ = mag.put(&MagSample {
                        t_us,
                        field_ut: [20.0, 0.5, 44.0],
                    });
                }
                if every(25.0) {
                    let _ = baro.put(&BaroSample {
                        t_us,
                        pressure_pa: 97_000.0,
                        temp_c: Some(15.0),
                    });
                }
                if every(5.0) {
                    let _ = gnss.put(&GnssFix {
                        t_us,
                        fix: FixType::Fix3D,
                        num_sv: 12,
                        lat_deg: 50.1,
                        lon_deg: 14.3,
                        height_ellipsoid_m: 350.0,
                        height_msl_m: Some(305.0),
                        vel_n_mps: Some(0.0),
                        vel_e_mps: Some(0.0),
                        vel_d_mps: Some(0.0),
                        ground_speed_mps: Some(0.0),
                        course_deg: Some(0.0),
                        hacc_m: Some(1.5),
                        vacc_m: Some(3.0),
                        sacc_mps: Some(0.2),
                        hdop: Some(0.8),
                        vdop: Some(1.2),
                        pdop: Some(1.4),
                        utc: None,
                    });
                }
            }
        })
    }

    fn bus_args(&self) -> Vec<String> {
        vec![
            "--vehicle".into(),
            self.vehicle.clone(),
            "--connect".into(),
            self.hub.clone(),
        ]
    }

    /// Start `ekf-worker ARGS… <bus options>` as process `name`.
    pub fn spawn(&mut self, name: &str, args: &[&str]) {
        let mut all: Vec<String> = args.iter().map(|a| a.to_string()).collect();
        all.extend(self.bus_args());
        self.procs.spawn(name, &exe(), &all, self.dir.path());
    }

    pub fn spawn_worker(&mut self, id: &str) {
        self.spawn(id, &["run", "--variant", "thesis", "--id", id]);
    }

    pub fn signal(&self, name: &str, sig: nix::sys::signal::Signal) {
        self.procs.signal(name, sig);
    }

    /// SIGKILL `name` and reap it.
    pub fn kill(&mut self, name: &str) {
        self.procs.kill(name);
    }

    /// Query a JSON command; `None` on no reply / error.
    pub fn query(&self, key: &str, body: Option<serde_json::Value>) -> Option<serde_json::Value> {
        let r = self
            .rt
            .block_on(
                self.bus
                    .query_json(key, body.as_ref(), Duration::from_secs(2)),
            )
            .ok()?;
        r.into_iter().find_map(|(_, v)| v.ok())
    }

    pub fn selector_status(&self) -> Option<serde_json::Value> {
        self.query(&self.bus.keys().cmd("selector", "status"), None)
    }

    /// Ids of the candidates the selector considers usable.
    pub fn usable(&self) -> Vec<String> {
        self.selector_status()
            .and_then(|s| {
                Some(
                    s.get("candidates")?
                        .as_array()?
                        .iter()
                        .filter(|c| c["usability"] == "Usable")
                        .filter_map(|c| c["id"].as_str().map(String::from))
                        .collect(),
                )
            })
            .unwrap_or_default()
    }

    pub fn wait_for(&self, what: &str, timeout: Duration, mut f: impl FnMut() -> bool) {
        let t0 = Instant::now();
        while !f() {
            if t0.elapsed() > timeout {
                self.dump_logs();
                panic!("timed out after {timeout:?} waiting for {what}");
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    pub fn dump_logs(&self) {
        if let Ok(rd) = std::fs::read_dir(self.dir.path()) {
            for e in rd.flatten() {
                let t = std::fs::read_to_string(e.path()).unwrap_or_default();
                let tail: Vec<_> = t.lines().rev().take(15).collect();
                eprintln!("---- {} (last lines)", e.path().display());
                for l in tail.into_iter().rev() {
                    eprintln!("{l}");
                }
            }
        }
    }

    pub fn seen_since(&self, t: Instant) -> Vec<Seen> {
        self.seen
            .lock()
            .unwrap()
            .iter()
            .filter(|s| s.at >= t)
            .cloned()
            .collect()
    }
}

impl Drop for Rig {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(f) = self.feeder.take() {
            let _ = f.join();
        }
    }
}

/// Largest interval between consecutive samples: (wall clock, sensor time µs).
pub fn max_gaps(s: &[Seen]) -> (Duration, u64) {
    let mut wall = Duration::ZERO;
    let mut sensor = 0;
    for w in s.windows(2) {
        wall = wall.max(w[1].at.duration_since(w[0].at));
        sensor = sensor.max(w[1].t_us.saturating_sub(w[0].t_us));
    }
    (wall, sensor)
}
