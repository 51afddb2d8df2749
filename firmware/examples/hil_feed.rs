//! Sends the synthetic vibration scenario as HIL records to the QEMU firmware's USART2
//! port: `cargo run -p firmware --example hil_feed -- 127.0.0.1:5761 [seconds] [--realtime]`.
//! With `--realtime` the records are paced at the 1 kHz sample rate; otherwise they go
//! as fast as the emulated UART takes them. The first record goes out once the board has
//! announced [`READY`](uavnav_firmware::hil::READY) on the line.
#[path = "../tests/common/mod.rs"]
mod common;
#[path = "../tests/qemu/mod.rs"]
mod qemu;

use std::io::Write;
use std::time::{Duration, Instant};

fn main() -> std::io::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let addr = args.first().map(String::as_str).unwrap_or("127.0.0.1:5761");
    let secs: u64 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(10);
    let realtime = args.iter().any(|a| a == "--realtime");
    let stream = common::record_stream(secs * 1000 + 1);
    let mut s = std::net::TcpStream::connect(addr)?;
    // QEMU drops what reaches the UART before the firmware has enabled its receiver.
    qemu::wait_board_ready(&mut s, Duration::from_secs(300));
    let t0 = Instant::now();
    // About 40 bytes per 1 ms tick; send in 100-tick slices.
    let per_slice = stream.len() / (secs as usize * 10).max(1);
    for (i, chunk) in stream.chunks(per_slice.max(1)).enumerate() {
        s.write_all(chunk)?;
        if realtime {
            let due = t0 + Duration::from_millis(100 * (i as u64 + 1));
            if let Some(d) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(d);
            }
        }
    }
    eprintln!(
        "sent {} bytes of HIL records in {:.1} s",
        stream.len(),
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}
