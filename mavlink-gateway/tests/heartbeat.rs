//! On the bus the gateway announces itself as what it is: its heartbeat on
//! `health/<node>` carries the MAVLink-gateway role (it borrowed the CAN gateway's
//! before the role existed, so a monitor counted two CAN gateways).
#![cfg(feature = "zenoh")]

use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use common::bus::{Bus, BusArgs};
use common::msg::{Heartbeat, NodeRole};

#[test]
fn heartbeat_carries_the_mavlink_gateway_role() {
    let port = {
        let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        l.local_addr().unwrap().port()
    };
    let udp = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let gcs = udp.local_addr().unwrap().port();
    let ep = format!("tcp/127.0.0.1:{port}");
    let mut child = Command::new(env!("CARGO_BIN_EXE_mavlink-gateway"))
        .args(["--vehicle", "hbtest", "--listen", &ep])
        .args(["--gcs", &format!("udpout:127.0.0.1:{gcs}")])
        .spawn()
        .unwrap();
    let got: Arc<Mutex<Vec<Heartbeat>>> = Arc::default();
    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(async {
        let args = BusArgs {
            vehicle: "hbtest".into(),
            connect: vec![ep.clone()],
            ..Default::default()
        };
        let mut bus = None;
        for _ in 0..50 {
            if let Ok(b) = Bus::open(&args).await {
                bus = Some(b);
                break;
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        let bus = bus.expect("zenoh session");
        let g2 = got.clone();
        let _sub = bus
            .subscribe::<Heartbeat, _>(&bus.keys().health("mavlink-gateway"), move |r| {
                g2.lock().unwrap().push(r.msg);
            })
            .await
            .unwrap();
        for _ in 0..100 {
            if got.lock().unwrap().len() >= 3 {
                break;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    });
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(child.id() as i32),
        nix::sys::signal::Signal::SIGINT,
    )
    .unwrap();
    let st = child.wait().unwrap();
    let hb = got.lock().unwrap();
    assert!(hb.len() >= 3, "{} heartbeats", hb.len());
    assert!(
        hb.iter()
            .all(|h| h.role == NodeRole::MavlinkGateway && h.node.as_str() == "mavlink-gateway"),
        "{hb:?}"
    );
    assert!(st.success(), "{st}");
}
