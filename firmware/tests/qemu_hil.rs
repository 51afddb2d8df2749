//! Hardware-in-the-loop in QEMU: the board binary (HIL mode) runs on the emulated
//! STM32F405 (`qemu-system-arm -M netduinoplus2`), raw device words go in on USART2, IBL
//! frames come out on USART1; the output must decode without a lost or corrupt frame and
//! match the host-only run of the same firmware code.
//!
//! Skipped when `qemu-system-arm` is not installed, unless `UAVNAV_REQUIRE_QEMU` is set
//! (then it fails). The image is taken from `UAVNAV_FIRMWARE_ELF` or built with
//! `cargo build -p firmware --release --target thumbv7em-none-eabihf --features board,hil --bin board`
//! into `target/hil` (a separate target dir, so the outer cargo's lock is not needed).

mod common;
mod qemu;

use std::io::{Read, Write};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use ::common::ibl::{IblDecoder, IblFrame, IblMessage};
use qemu::{connect_retry, firmware_elf, qemu_available, wait_board_ready};
use testkit::free_port;
use uavnav_firmware::app::AppConfig;
use uavnav_firmware::hil::{handle_record, hil_app, Decoder, HilStats};

/// Seconds of 1 kHz sensor data sent through QEMU.
const SECONDS: u64 = 5;

struct Kill(Child);
impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn decode(bytes: &[u8]) -> (Vec<IblFrame>, ::common::ibl::IblStats) {
    let mut d = IblDecoder::new();
    let f: Vec<_> = d.feed(bytes).collect();
    (f, *d.stats())
}

fn host_only(stream: &[u8]) -> Vec<u8> {
    let mut app = hil_app(AppConfig::default(), None).unwrap();
    app.start(|_| {});
    let mut dec = Decoder::new();
    let mut st = HilStats::default();
    let mut out = Vec::new();
    for &b in stream {
        if let Some(r) = dec.push(b) {
            handle_record(&mut app, &r, &mut st, &mut |f: &[u8; 16]| {
                out.extend_from_slice(f)
            });
        }
    }
    out
}

fn floats(m: &IblMessage) -> Vec<f32> {
    match *m {
        IblMessage::DeltaAngle { dtheta_rad: v }
        | IblMessage::DeltaVel { dvel_mps: v }
        | IblMessage::Mag { field_ut: v }
        | IblMessage::VibAccel { accel_rms_mps2: v }
        | IblMessage::VibGyro { gyro_rms_rad_s: v } => v.to_vec(),
        IblMessage::Baro {
            pressure_pa,
            temp_c,
        } => vec![pressure_pa, temp_c],
        _ => vec![],
    }
}

#[test]
fn qemu_firmware_matches_host_path() {
    if !qemu_available("QEMU HIL test") {
        return;
    }
    let elf = firmware_elf();
    let (p_ibl, p_hil) = (free_port(), free_port());
    let _qemu = Kill(
        Command::new("qemu-system-arm")
            .args([
                "-M",
                "netduinoplus2",
                "-nographic",
                "-monitor",
                "none",
                "-kernel",
            ])
            .arg(&elf)
            .arg("-serial")
            .arg(format!("tcp:127.0.0.1:{p_ibl},server,nowait"))
            .arg("-serial")
            .arg(format!("tcp:127.0.0.1:{p_hil},server,nowait"))
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start qemu"),
    );
    let mut ibl = connect_retry(p_ibl, Duration::from_secs(10));
    let mut hil = connect_retry(p_hil, Duration::from_secs(10));
    let stream = common::record_stream(SECONDS * 1000 + 1);
    let expected = host_only(&stream);
    // Bytes that reach the UART before the firmware enables its receiver are dropped
    // (loaded runs lost the first 5–50 records that way): send after READY.
    wait_board_ready(&mut hil, Duration::from_secs(300));

    let t0 = Instant::now();
    let tx = std::thread::spawn({
        let stream = stream.clone();
        move || {
            hil.write_all(&stream).unwrap();
            hil
        }
    });
    ibl.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    let mut got = Vec::new();
    let mut buf = [0u8; 65536];
    // QEMU's speed depends on what else the host runs (one loaded run took 10× as long
    // as an idle one): give up only when the firmware stops producing output, with a
    // generous cap on the whole.
    let stall = Duration::from_secs(60);
    let cap = Instant::now() + Duration::from_secs(1200);
    let mut last_progress = Instant::now();
    while got.len() < expected.len() && last_progress.elapsed() < stall && Instant::now() < cap {
        match ibl.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => {
                got.extend_from_slice(&buf[..n]);
                last_progress = Instant::now();
            }
            Err(e)
                if e.kind() == std::io::ErrorKind::WouldBlock
                    || e.kind() == std::io::ErrorKind::TimedOut =>
            {
                if tx.is_finished() && got.len() >= expected.len() {
                    break;
                }
            }
            Err(e) => panic!("IBL read: {e}"),
        }
    }
    let _hil = tx.join().unwrap();
    let elapsed = t0.elapsed().as_secs_f64();

    let (fq, sq) = decode(&got);
    let (fh, _) = decode(&expected);
    println!(
        "QEMU HIL: {} s of 1 kHz raw words ({} bytes) -> {} IBL frames in {:.1} s wall",
        SECONDS,
        stream.len(),
        fq.len(),
        elapsed
    );
    println!(
        "  decoder: checksum errors {}, lost {}, resyncs {}",
        sq.checksum_errors, sq.lost_frames, sq.resyncs
    );
    assert_eq!(sq.checksum_errors, 0, "corrupt frames");
    assert_eq!(sq.lost_frames, 0, "lost frames");
    assert_eq!(sq.resyncs, 0, "resynchronisations");
    assert_eq!(fq.len(), fh.len(), "frame count QEMU vs host");
    // Values: same identifiers and sequence numbers; floats within 1e-6 relative
    // (the same IEEE-754 single-precision operations run on both, so we expect 0).
    let mut max_rel = 0.0f32;
    let mut identical = 0;
    for (q, h) in fq.iter().zip(&fh) {
        assert_eq!(q.seq, h.seq);
        assert_eq!(q.msg.id(), h.msg.id());
        if q.msg == h.msg {
            identical += 1;
        }
        for (a, b) in floats(&q.msg).iter().zip(floats(&h.msg)) {
            let rel = (a - b).abs() / b.abs().max(1e-3);
            max_rel = max_rel.max(rel);
        }
    }
    println!(
        "  frames identical to the host-only path: {identical}/{}; max relative float difference {max_rel:e}",
        fh.len()
    );
    assert!(max_rel <= 1e-6);
    let n_imu = fq
        .iter()
        .filter(|f| matches!(f.msg, IblMessage::DeltaAngle { .. }))
        .count();
    assert_eq!(n_imu as u64, SECONDS * 200);
}
