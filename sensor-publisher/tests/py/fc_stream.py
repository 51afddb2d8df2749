#!/usr/bin/env python3
"""A flight controller's MAVLink stream, made with pymavlink from a replay CSV v1 file.

Sends HIGHRES_IMU (imu rows; dimu rows as rates over their interval; mag rows as
mag-only HIGHRES_IMU), SCALED_PRESSURE
(baro), GPS_RAW_INT (gnss, alt = h - 30 m MSL, alt_ellipsoid = h), ATTITUDE and
GLOBAL_POSITION_INT (truth), SYSTEM_TIME and HEARTBEAT (1 Hz) to a UDP port, paced at
--speed x real time, and writes what it sent as a .tlog. On the way it:
  * sends the first --v1-s seconds as MAVLink 1 frames, signs frames after --sign-from-s,
  * corrupts one HIGHRES_IMU frame (bad checksum) at --corrupt-at-s,
  * "unplugs" the board at --gap-at-s: the frames of the next --gap-s seconds of data are
    never sent (their sequence numbers are used up, as a board that keeps running) and the
    link is silent for --silence-s of wall time; before resuming it re-sends the last
    --dups HIGHRES_IMU frames from before the gap (stale data with new sequence numbers),
  * answers COMMAND_LONG(SET_MESSAGE_INTERVAL) with COMMAND_ACK and records the requests.
Prints a JSON summary on stdout.
"""
import argparse
import json
import math
import os
import socket
import struct
import sys
import time

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import ardupilotmega as mav2  # noqa: E402

GEOID_SEP_M = 30.0
UNIX0_US = 1_797_033_600_000_000  # 2026-12-12T00:00:00Z


class Sink:
    def write(self, b):
        pass


def read_csv(path):
    rows = []
    with open(path) as f:
        for line in f:
            if line.startswith("#") or not line.strip():
                continue
            p = line.rstrip("\n").split(",")
            rows.append((int(p[0]), p[1], p[2:]))
    return rows


def num(s):
    return float(s) if s != "" else None


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--csv", required=True)
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--tlog", required=True)
    ap.add_argument("--speed", type=float, default=4.0)
    ap.add_argument("--v1-s", type=float, default=1.0)
    ap.add_argument("--sign-from-s", type=float, default=3.0)
    ap.add_argument("--corrupt-at-s", type=float, default=2.0)
    ap.add_argument("--gap-at-s", type=float, default=4.0)
    ap.add_argument("--gap-s", type=float, default=0.5)
    ap.add_argument("--silence-s", type=float, default=1.4)
    ap.add_argument("--dups", type=int, default=5)
    ap.add_argument("--boot-offset-us", type=int, default=1_000_000,
                    help="board boot clock = CSV t_us + this (a board never samples at boot time 0)")
    a = ap.parse_args()

    rows = read_csv(a.csv)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    dest = ("127.0.0.1", a.port)
    mav = mav2.MAVLink(Sink(), srcSystem=1, srcComponent=1)
    rx = mav2.MAVLink(Sink(), srcSystem=1, srcComponent=1)
    rx.robust_parsing = True
    tlog = open(a.tlog, "wb")
    t0_data = rows[0][0]
    wall0 = time.monotonic()
    summary = {
        "imu_sent": [], "mag_sent": [], "baro_sent": [], "gnss_sent": [], "att_sent": 0, "gpi_sent": 0,
        "seq_skipped": 0, "corrupted_t_us": None, "dup_t_us": [], "frames": 0,
        "v1_frames": 0, "signed_frames": 0, "requests": {}, "source_heartbeats": 0,
        "source_bad": 0, "gap_rows": [],
    }
    last_imu_frames = []
    state = {"gap_done": False, "corrupted": False, "next_hb_us": t0_data, "signing": False}

    def poll_rx():
        while True:
            try:
                data, addr = sock.recvfrom(4096)
            except BlockingIOError:
                return
            for m in rx.parse_buffer(data) or []:
                t = m.get_type()
                if t == "BAD_DATA":
                    summary["source_bad"] += 1
                elif t == "HEARTBEAT":
                    summary["source_heartbeats"] += 1
                elif t == "COMMAND_LONG" and m.command == mav2.MAV_CMD_SET_MESSAGE_INTERVAL:
                    summary["requests"][str(int(m.param1))] = m.param2
                    ack = mav2.MAVLink_command_ack_message(m.command, mav2.MAV_RESULT_ACCEPTED, 0, 0, 255, 191)
                    send([ack], None)

    def pack(msg, t_rel_s):
        v1 = t_rel_s < a.v1_s
        if not v1 and t_rel_s >= a.sign_from_s and not state["signing"]:
            mav.signing.secret_key = bytes(range(32))
            mav.signing.link_id = 1
            mav.signing.timestamp = 1
            mav.signing.sign_outgoing = True
            state["signing"] = True
        b = msg.pack(mav, force_mavlink1=v1)
        mav.seq = (mav.seq + 1) % 256
        summary["frames"] += 1
        if v1:
            summary["v1_frames"] += 1
        elif state["signing"]:
            summary["signed_frames"] += 1
        return bytes(b)

    def send(msgs, t_rel_s):
        if t_rel_s is None:
            frames = [bytes(m.pack(mav)) for m in msgs]
            mav.seq = (mav.seq + len(msgs)) % 256
        else:
            frames = [pack(m, t_rel_s) for m in msgs]
        data = b"".join(frames)
        sock.sendto(data, dest)
        now_us = UNIX0_US + int((time.monotonic() - wall0) * 1e6)
        for fr in frames:
            tlog.write(struct.pack(">Q", now_us) + fr)
        return frames

    i = 0
    while i < len(rows):
        t = rows[i][0]
        batch = []
        while i < len(rows) and rows[i][0] == t:
            batch.append(rows[i])
            i += 1
        t_rel = (t - t0_data) * 1e-6
        tb = t + a.boot_offset_us
        # pace
        due = wall0 + t_rel / a.speed + (a.silence_s if state["gap_done"] else 0.0)
        d = due - time.monotonic()
        if d > 0:
            time.sleep(d)
        poll_rx()
        msgs = []
        kinds = []
        if t >= state["next_hb_us"]:
            state["next_hb_us"] += 1_000_000
            msgs.append(mav2.MAVLink_heartbeat_message(
                mav2.MAV_TYPE_FIXED_WING, mav2.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, mav2.MAV_STATE_ACTIVE, 3))
            msgs.append(mav2.MAVLink_system_time_message(UNIX0_US + t, tb // 1000))
            kinds.append(None)
            kinds.append(None)
        for (_, kind, f) in batch:
            if kind in ("imu", "dimu"):
                if kind == "imu":
                    g = [float(x) for x in f[0:3]]
                    acc = [float(x) for x in f[3:6]]
                else:
                    dt = float(f[0])
                    g = [float(x) / dt for x in f[1:4]]
                    acc = [float(x) / dt for x in f[4:7]]
                m = mav2.MAVLink_highres_imu_message(
                    tb, acc[0], acc[1], acc[2], g[0], g[1], g[2], 0, 0, 0, 0, 0, 0, 0, 0x3F, 0)
                msgs.append(m)
                kinds.append(("imu", t))
            elif kind == "mag":
                mg = [float(x) / 100.0 for x in f[0:3]]
                msgs.append(mav2.MAVLink_highres_imu_message(
                    tb, 0, 0, 0, 0, 0, 0, mg[0], mg[1], mg[2], 0, 0, 0, 0, 0x1C0, 0))
                kinds.append(("mag", t))
            elif kind == "baro":
                p_pa = float(f[0])
                tc = num(f[1]) if len(f) > 1 else None
                msgs.append(mav2.MAVLink_scaled_pressure_message(
                    tb // 1000, p_pa / 100.0, 0.0, int(round((tc or 0.0) * 100)), 0))
                kinds.append(("baro", t))
            elif kind == "gnss":
                fix, nsv = int(f[0]), int(f[1])
                lat, lon, h = float(f[2]), float(f[3]), float(f[4])
                vn, ve = num(f[5]), num(f[6])
                hacc, vacc, sacc = num(f[8]), num(f[9]), num(f[10])
                if vn is not None and ve is not None:
                    vel = int(round(math.hypot(vn, ve) * 100))
                    cog = int(round((math.degrees(math.atan2(ve, vn)) % 360.0) * 100)) % 36000
                else:
                    vel, cog = 65535, 65535
                msgs.append(mav2.MAVLink_gps_raw_int_message(
                    tb, fix, int(round(lat * 1e7)), int(round(lon * 1e7)),
                    int(round((h - GEOID_SEP_M) * 1000)), 90, 150, vel, cog, nsv,
                    int(round(h * 1000)),
                    int(round(hacc * 1000)) if hacc else 0,
                    int(round(vacc * 1000)) if vacc else 0,
                    int(round(sacc * 1000)) if sacc else 0, 0, 0))
                kinds.append(("gnss", t))
            elif kind == "truth":
                lat, lon, h = num(f[0]), num(f[1]), num(f[2])
                vn, ve, vd = num(f[3]), num(f[4]), num(f[5])
                r, p, y = num(f[6]), num(f[7]), num(f[8])
                if r is not None and p is not None and y is not None:
                    yaw = math.radians(y)
                    if yaw > math.pi:
                        yaw -= 2 * math.pi
                    msgs.append(mav2.MAVLink_attitude_message(
                        tb // 1000, math.radians(r), math.radians(p), yaw, 0, 0, 0))
                    kinds.append(("att", t))
                if lat is not None and h is not None:
                    msgs.append(mav2.MAVLink_global_position_int_message(
                        tb // 1000, int(round(lat * 1e7)), int(round(lon * 1e7)),
                        int(round((h - GEOID_SEP_M) * 1000)), 0,
                        int(round((vn or 0) * 100)), int(round((ve or 0) * 100)),
                        int(round((vd or 0) * 100)), 65535))
                    kinds.append(("gpi", t))
        if not msgs:
            continue
        in_gap = a.gap_at_s <= t_rel < a.gap_at_s + a.gap_s
        if in_gap:
            # The board runs on, the link is down: these frames are lost.
            for m, k in zip(msgs, kinds):
                m.pack(mav)
                mav.seq = (mav.seq + 1) % 256
                summary["seq_skipped"] += 1
                if k is not None:
                    summary["gap_rows"].append(list(k))
            continue
        if t_rel >= a.gap_at_s + a.gap_s and not state["gap_done"]:
            state["gap_done"] = True
            time.sleep(a.silence_s)
            poll_rx()
            # Stale frames from before the gap, re-sent with fresh sequence numbers.
            for (tt, m) in last_imu_frames[-a.dups:]:
                send([m], t_rel)
                summary["dup_t_us"].append(tt)
        corrupt = (not state["corrupted"]) and t_rel >= a.corrupt_at_s
        frames = []
        for m, k in zip(msgs, kinds):
            b = pack(m, t_rel)
            if corrupt and k is not None and k[0] == "imu":
                b = bytearray(b)
                b[12] ^= 0x55
                b = bytes(b)
                corrupt = False
                state["corrupted"] = True
                summary["corrupted_t_us"] = k[1]
            elif k is not None:
                if k[0] in ("imu", "mag", "baro", "gnss"):
                    summary[k[0] + "_sent"].append(k[1])
                elif k[0] == "att":
                    summary["att_sent"] += 1
                elif k[0] == "gpi":
                    summary["gpi_sent"] += 1
            if k is not None and k[0] == "imu":
                last_imu_frames.append((k[1], m))
                del last_imu_frames[:-a.dups]
            frames.append(b)
        data = b"".join(frames)
        sock.sendto(data, dest)
        now_us = UNIX0_US + int((time.monotonic() - wall0) * 1e6)
        for fr in frames:
            tlog.write(struct.pack(">Q", now_us) + fr)
    # Let the source ask (its requests are repeated every 5 s) and drain its answers.
    end = time.monotonic() + 0.5
    while time.monotonic() < end:
        poll_rx()
        time.sleep(0.02)
    tlog.close()
    for k in ("imu_sent", "mag_sent", "baro_sent", "gnss_sent"):
        summary[k] = len(summary[k])
    print(json.dumps(summary))


if __name__ == "__main__":
    sys.exit(main())
