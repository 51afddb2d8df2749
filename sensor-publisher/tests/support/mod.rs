//! Shared set-up of the publisher's Zenoh tests: a listening peer on a free loopback port
//! that the binary under test connects to.
#![allow(dead_code)]

use std::process::{Command, Output};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use common::bus::{Bus, BusArgs, BusMessage};

/// The test's own Zenoh session and the endpoint it listens on.
pub struct Hub {
    pub rt: tokio::runtime::Runtime,
    pub bus: Bus,
    pub endpoint: String,
}

/// A hub for `vehicle` (multicast scouting off, listening on `tcp/127.0.0.1:<free port>`).
pub fn hub(vehicle: &str) -> Hub {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let bus = rt
        .block_on(Bus::open(&BusArgs {
            vehicle: vehicle.into(),
            listen: vec![endpoint.clone()],
            ..Default::default()
        }))
        .unwrap();
    Hub { rt, bus, endpoint }
}

impl Hub {
    /// Count the messages of type `T` on `key`; the subscription lasts as long as the
    /// returned handle.
    pub fn count<T: BusMessage>(&self, key: &str) -> (Arc<AtomicU64>, Box<dyn Send>) {
        let n = Arc::new(AtomicU64::new(0));
        let n2 = n.clone();
        let (s, _) = self
            .rt
            .block_on(self.bus.subscribe::<T, _>(key, move |_| {
                n2.fetch_add(1, Ordering::Relaxed);
            }))
            .unwrap();
        (n, Box::new(s))
    }
}

/// Run `cmd` to its end, panic with its stderr if it failed, and give its last samples
/// 300 ms to reach the subscribers.
pub fn run_to_end(cmd: &mut Command) -> Output {
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    std::thread::sleep(Duration::from_millis(300));
    out
}
