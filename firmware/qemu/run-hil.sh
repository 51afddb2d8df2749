#!/usr/bin/env bash
# Hardware-in-the-loop runs of the sensor-board firmware in QEMU (netduinoplus2 = STM32F405).
#
#   firmware/qemu/run-hil.sh            # check: build, run, verify IBL output vs host path,
#                                       # then the pipeline (board -> sensor-publisher ->
#                                       # ekf-worker) vs the host-only estimate
#   firmware/qemu/run-hil.sh serve [IBL_PORT] [HIL_PORT]
#                                       # run QEMU in the foreground: IBL frames on
#                                       # tcp IBL_PORT (USART1, default 5760), HIL records
#                                       # in on tcp HIL_PORT (USART2, default 5761)
#
# In serve mode the board starts when the IBL reader connects (QEMU waits for it, so no
# frame goes out unread) and listens for HIL records from then on:
#   sensor-publisher --source ibl:tcp:127.0.0.1:5760 ...
#   sensor-publisher simulate --scenario circuit --duration 60 --imu-rate 1000 \
#       --out /dev/null --raw-out flight.hil && cat flight.hil > /dev/tcp/127.0.0.1/5761
#   (as fast as the board goes; in real time: send the pace record first,
#    { printf '\xa5\x5a\x06\x01\x01\x08\x15'; cat flight.hil; } > /dev/tcp/127.0.0.1/5761)
#   (or the synthetic feed: cargo run -p firmware --example hil_feed -- 127.0.0.1:5761 60 --realtime)
# `uavnav demo --firmware qemu` does all of this itself, in real time.
set -euo pipefail
root="$(cd "$(dirname "$0")/../.." && pwd)"
cd "$root"
mode="${1:-check}"
case "$mode" in
  check)
    command -v qemu-system-arm >/dev/null || { echo "qemu-system-arm missing (apt-get install qemu-system-arm)" >&2; exit 1; }
    UAVNAV_REQUIRE_QEMU=1 cargo test -p firmware --test qemu_hil -- --nocapture
    # needs sensor-publisher and ekf-worker built with Zenoh in target/debug
    cargo build -p sensor-publisher -p ekf-worker
    UAVNAV_REQUIRE_QEMU=1 cargo test -p firmware --test qemu_pipeline -- --nocapture
    ;;
  serve)
    ibl_port="${2:-5760}"; hil_port="${3:-5761}"
    CARGO_TARGET_DIR="$root/target/hil" cargo build -p firmware --release \
      --target thumbv7em-none-eabihf --features board,hil --bin board
    elf="$root/target/hil/thumbv7em-none-eabihf/release/board"
    echo "IBL out: tcp 127.0.0.1:$ibl_port   HIL records in: tcp 127.0.0.1:$hil_port" >&2
    exec qemu-system-arm -M netduinoplus2 -nographic -monitor none -kernel "$elf" \
      -serial "tcp:127.0.0.1:$ibl_port,server=on,wait=on" \
      -serial "tcp:127.0.0.1:$hil_port,server=on,wait=off"
    ;;
  *) echo "usage: $0 [check|serve [IBL_PORT] [HIL_PORT]]" >&2; exit 2 ;;
esac
