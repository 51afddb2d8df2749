//! What the QEMU tests share: whether QEMU is there (and whether CI requires it), the
//! board image built for the HIL mode, and connecting to a QEMU serial port.
#![allow(dead_code)]

use std::net::TcpStream;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// `true` when `qemu-system-arm` runs. Without it: panics when `UAVNAV_REQUIRE_QEMU` is
/// set (CI), otherwise says that `test` is skipped and returns `false`.
pub fn qemu_available(test: &str) -> bool {
    let ok = Command::new("qemu-system-arm")
        .arg("--version")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    if !ok {
        if std::env::var_os("UAVNAV_REQUIRE_QEMU").is_some() {
            panic!("UAVNAV_REQUIRE_QEMU is set but qemu-system-arm is not installed");
        }
        eprintln!("qemu-system-arm not installed: {test} skipped");
    }
    ok
}

/// The workspace root.
pub fn workspace_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The HIL board image: `UAVNAV_FIRMWARE_ELF`, or built with
/// `cargo build -p firmware --release --target thumbv7em-none-eabihf --features board,hil --bin board`
/// into `target/hil` (a separate target dir, so the outer cargo's lock is not needed).
pub fn firmware_elf() -> PathBuf {
    if let Ok(p) = std::env::var("UAVNAV_FIRMWARE_ELF") {
        return PathBuf::from(p);
    }
    let root = workspace_root();
    let target_dir = root.join("target").join("hil");
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let st = Command::new(cargo)
        .current_dir(&root)
        .args([
            "build",
            "-p",
            "firmware",
            "--release",
            "--target",
            "thumbv7em-none-eabihf",
            "--features",
            "board,hil",
            "--bin",
            "board",
        ])
        .env("CARGO_TARGET_DIR", &target_dir)
        .status()
        .expect("run cargo");
    assert!(st.success(), "firmware build failed");
    target_dir.join("thumbv7em-none-eabihf/release/board")
}

/// Connect to a QEMU serial port (`-serial tcp:…,server`), retrying until `timeout`.
pub fn connect_retry(port: u16, timeout: Duration) -> TcpStream {
    let t0 = Instant::now();
    loop {
        match TcpStream::connect(("127.0.0.1", port)) {
            Ok(s) => return s,
            Err(_) if t0.elapsed() < timeout => std::thread::sleep(Duration::from_millis(50)),
            Err(e) => panic!("QEMU serial port {port}: {e}"),
        }
    }
}

/// Wait for the board's [`READY`](uavnav_firmware::hil::READY) byte on the HIL line
/// (the firmware has enabled the receiver; bytes sent before that are dropped by QEMU's
/// UART model). QEMU's speed follows the host's load, hence the generous `timeout`.
pub fn wait_board_ready(hil: &mut TcpStream, timeout: Duration) {
    use std::io::Read;
    let t0 = Instant::now();
    hil.set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let mut b = [0u8; 64];
    loop {
        match hil.read(&mut b) {
            Ok(0) => panic!("QEMU closed the HIL port before the board was ready"),
            Ok(n) if b[..n].contains(&uavnav_firmware::hil::READY) => break,
            Ok(_) => {}
            Err(e)
                if e.kind() == std::io::ErrorKind::WouldBlock
                    || e.kind() == std::io::ErrorKind::TimedOut => {}
            Err(e) => panic!("HIL port: {e}"),
        }
        assert!(
            t0.elapsed() < timeout,
            "the board sent no READY on the HIL line within {timeout:?}"
        );
    }
    hil.set_read_timeout(None).unwrap();
    println!("board ready after {:.2} s", t0.elapsed().as_secs_f64());
}
