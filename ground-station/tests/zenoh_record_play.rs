//! Zenoh → MCAP → replay CSV, and MCAP → Zenoh, with two peer sessions on loopback.
#![cfg(feature = "zenoh")]

use std::io::Cursor;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::bus::{Bus, BusArgs, Qos};
use common::keys::RawTopic;
use common::msg::{ClipFlags, FixType, GnssFix, ImuData, ImuSample};
use common::replay::ReplayRecord;
use ground_station::{live, mcap_io};
use testkit::free_port;

fn imu(i: u64) -> ImuSample {
    ImuSample {
        t_us: 10_000_000 + i * 2_000,
        data: ImuData::Rate {
            gyro_rad_s: [0.001 * i as f64, -0.02, 0.3 / (i + 1) as f64],
            accel_mps2: [0.12, -0.07, -9.806_65],
        },
        temp_c: None,
        clip: ClipFlags::default(),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn record_convert_and_play_back() {
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let a = Bus::open(&BusArgs {
        listen: vec![ep.clone()],
        ..Default::default()
    })
    .await
    .unwrap();
    let b = Bus::open(&BusArgs {
        connect: vec![ep],
        ..Default::default()
    })
    .await
    .unwrap();

    // Recorder on session b, raw topics only.
    let stop = Arc::new(AtomicBool::new(false));
    let (st, sess) = (stop.clone(), b.session().clone());
    let rec = tokio::spawn(async move {
        live::record(
            &sess,
            "uavnav/ul-01/raw/**",
            Cursor::new(Vec::new()),
            None,
            st,
        )
        .await
    });
    // Wait until the sessions route to each other: a probe on a key the recorder ignores.
    let (ptx, prx) = std::sync::mpsc::channel();
    let _probe_sub = b
        .session()
        .declare_subscriber("uavnav/ul-01/status/probe")
        .callback(move |_| {
            let _ = ptx.send(());
        })
        .await
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        a.session()
            .put("uavnav/ul-01/status/probe", "{}")
            .await
            .unwrap();
        if prx.recv_timeout(Duration::from_millis(50)).is_ok() {
            break;
        }
        assert!(Instant::now() < deadline, "sessions did not connect");
    }
    tokio::time::sleep(Duration::from_millis(200)).await;

    let pi = a
        .publisher::<ImuSample>(&a.keys().raw(RawTopic::Imu), Qos::STATUS)
        .await
        .unwrap();
    let pg = a
        .publisher::<GnssFix>(&a.keys().raw(RawTopic::Gnss), Qos::STATUS)
        .await
        .unwrap();
    let mut published = Vec::new();
    for i in 0..300u64 {
        let m = imu(i);
        pi.put(&m).unwrap();
        published.push(ReplayRecord::Imu(m));
        if i % 50 == 0 {
            let g = GnssFix {
                t_us: m.t_us,
                fix: FixType::Fix3D,
                num_sv: 12,
                lat_deg: 49.1 + i as f64 * 1e-6,
                lon_deg: 16.6,
                height_ellipsoid_m: 250.25,
                vel_n_mps: Some(3.0),
                vel_e_mps: Some(-1.0),
                vel_d_mps: Some(0.1),
                hacc_m: Some(1.2),
                vacc_m: Some(2.0),
                sacc_mps: Some(0.3),
                ..Default::default()
            };
            pg.put(&g).unwrap();
            published.push(ReplayRecord::Gnss(g));
        }
        if i % 20 == 0 {
            tokio::time::sleep(Duration::from_millis(2)).await;
        }
    }
    tokio::time::sleep(Duration::from_millis(800)).await;
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let (cur, stats) = rec.await.unwrap().unwrap();
    assert_eq!(stats.messages, 306, "{stats:?}");
    let bytes = cur.into_inner();

    // The file reads back with channels per key, times, and converts to exactly the
    // published messages.
    let (msgs, err) = mcap_io::read_recording(&bytes);
    assert!(err.is_none());
    assert!(msgs
        .iter()
        .all(|m| m.log_time_ns > 1_600_000_000_000_000_000));
    assert!(msgs
        .iter()
        .all(|m| m.publish_time_ns <= m.log_time_ns + 1_000_000_000));
    let (recs, cs) = mcap_io::to_records(&msgs, None);
    assert_eq!(cs.undecodable, 0);
    published.sort_by_key(|r| r.t_us());
    assert_eq!(recs, published);
    let mut csv = Vec::new();
    mcap_io::write_replay(&msgs, None, "t.mcap", &mut csv).unwrap();
    let (back, _, _) = common::replay::read_all(&csv[..]).unwrap();
    assert_eq!(back.len(), published.len());

    // Play the recording from b; a subscriber on a sees the same payloads in order.
    let got = Arc::new(Mutex::new(Vec::<Vec<u8>>::new()));
    let g2 = got.clone();
    let _sub = a
        .session()
        .declare_subscriber("uavnav/ul-01/raw/imu")
        .callback(move |s| g2.lock().unwrap().push(s.payload().to_bytes().into_owned()))
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    let mut sorted = msgs.clone();
    sorted.sort_by_key(|m| m.log_time_ns);
    let t = Instant::now();
    let n = live::play(b.session(), &sorted, 4.0, Arc::new(AtomicBool::new(false)))
        .await
        .unwrap();
    let span_s = (sorted.last().unwrap().log_time_ns - sorted[0].log_time_ns) as f64 / 1e9;
    assert!(t.elapsed().as_secs_f64() >= span_s / 4.0 * 0.9);
    assert_eq!(n, 306);
    let deadline = Instant::now() + Duration::from_secs(5);
    while got.lock().unwrap().len() < 300 && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let got = got.lock().unwrap();
    let want: Vec<&Vec<u8>> = sorted
        .iter()
        .filter(|m| m.topic.ends_with("raw/imu"))
        .map(|m| &m.data)
        .collect();
    assert_eq!(got.len(), want.len());
    assert!(got.iter().zip(want).all(|(g, w)| g == w));
}
