#!/usr/bin/env python3
"""Decode everything mavlink-gateway sends with pymavlink and check it.

Listens on two UDP ports (ground station, autopilot), prints READY, collects frames until
--seconds have passed, then checks against the JSON-lines input the gateway replayed:
  * every frame is MAVLink 2 (0xFD), from the configured system/component, and decodes
    with pymavlink's CRC-extra table (no BAD_DATA);
  * the message set of each link;
  * each message's rate within 5 % while the input is fresh;
  * the values equal the input's nav/selected (and the GNSS fix's for GPS_RAW_INT);
  * staleness: ATTITUDE etc. stop within nav_timeout after the last input, STATUSTEXTs
    say stale and lost, HEARTBEAT goes to MAV_STATE_EMERGENCY;
  * the selector switch is announced.
Exits 1 listing every failed check; prints a JSON summary.
"""
import argparse
import json
import math
import os
import socket
import sys
import time

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import ardupilotmega as mav2  # noqa: E402


class Sink:
    def write(self, b):
        pass


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--gcs-port", type=int, required=True)
    ap.add_argument("--ap-port", type=int, required=True)
    ap.add_argument("--jsonl", required=True)
    ap.add_argument("--seconds", type=float, required=True)
    ap.add_argument("--sysid", type=int, default=1)
    ap.add_argument("--compid", type=int, default=197)
    ap.add_argument("--rates", required=True, help="JSON {MSG: Hz}")
    ap.add_argument("--timeout-ms", type=float, default=1000)
    a = ap.parse_args()
    rates = json.loads(a.rates)

    socks = {}
    parsers = {}
    for role, port in (("gcs", a.gcs_port), ("ap", a.ap_port)):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", port))
        s.settimeout(0.005)
        socks[role] = s
        p = mav2.MAVLink(Sink())
        p.robust_parsing = True
        parsers[role] = p
    print("READY", flush=True)
    got = {"gcs": [], "ap": []}
    bad = []
    non_v2 = 0
    t_end = time.monotonic() + a.seconds
    t_first = None
    while time.monotonic() < t_end:
        for role, s in socks.items():
            try:
                data, _ = s.recvfrom(4096)
            except socket.timeout:
                continue
            now = time.monotonic()
            if t_first is None:
                t_first = now
            if data[0] != 0xFD:
                non_v2 += 1
            for m in parsers[role].parse_buffer(data) or []:
                if m.get_type() == "BAD_DATA":
                    bad.append(repr(m))
                    continue
                if m.get_msgbuf()[0] != 0xFD:
                    non_v2 += 1
                got[role].append((now - t_first, m))

    lines = [json.loads(l) for l in open(a.jsonl) if l.strip()]
    navs = [l["selected"]["nav"] for l in lines if "selected" in l]
    gnss = [l["gnss"] for l in lines if "gnss" in l]
    t_last_input = max(l["at_ms"] for l in lines) / 1000.0
    fails = []

    def check(cond, what):
        if not cond:
            fails.append(what)

    check(not bad, f"frames pymavlink could not decode (CRC/CRC-extra): {bad[:3]}")
    check(non_v2 == 0, f"{non_v2} frames not MAVLink 2")
    for role in got:
        for _, m in got[role]:
            h = m.get_header()
            if (h.srcSystem, h.srcComponent) != (a.sysid, a.compid):
                fails.append(f"{role}: {m.get_type()} from {h.srcSystem}/{h.srcComponent}")
                break
    types = {r: sorted({m.get_type() for _, m in got[r]}) for r in got}
    want_gcs = {"HEARTBEAT", "ATTITUDE", "ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT",
                "GPS_RAW_INT", "EKF_STATUS_REPORT", "NAMED_VALUE_FLOAT", "STATUSTEXT"}
    want_ap = {"HEARTBEAT", "GPS_INPUT", "ODOMETRY", "STATUSTEXT"}
    check(set(types["gcs"]) == want_gcs, f"gcs message set {types['gcs']}")
    check(set(types["ap"]) == want_ap, f"autopilot message set {types['ap']}")

    # The input's clock: the first message arrives right after the first input line.
    fresh_end = t_last_input
    # Rates while fresh (skip the first 0.3 s), from the mean interval.
    measured = {}
    for name, hz in rates.items():
        role = "ap" if name in ("GPS_INPUT", "ODOMETRY") else "gcs"
        ts = [t for t, m in got[role] if m.get_type() == name and 0.3 <= t <= fresh_end - 0.05
              and (name != "NAMED_VALUE_FLOAT" or m.name == "tr_gnss_p")]
        if name == "HEARTBEAT":
            ts = [t for t, m in got[role] if m.get_type() == name]
        if len(ts) < 3:
            fails.append(f"{name}: only {len(ts)} messages")
            continue
        r = (len(ts) - 1) / (ts[-1] - ts[0])
        measured[name] = r
        check(abs(r - hz) <= 0.05 * hz, f"{name}: {r:.2f} Hz, configured {hz}")

    def f32(x):
        import struct
        return struct.unpack("f", struct.pack("f", x))[0]

    rolls = {f32(math.radians(n["roll_deg"])) for n in navs}
    lats = {int(round(n["lat_deg"] * 1e7)) for n in navs}
    quats = {tuple(f32(q) for q in n["quat_nb"]) for n in navs}
    geoid = gnss[-1]["height_ellipsoid_m"] - gnss[-1]["height_msl_m"]
    alts = {int(round((n["height_m"] - geoid) * 1000)) for n in navs}
    for t, m in got["gcs"]:
        ty = m.get_type()
        if ty == "ATTITUDE":
            check(m.roll in rolls, f"ATTITUDE roll {m.roll} not an input value")
        elif ty == "ATTITUDE_QUATERNION":
            check((m.q1, m.q2, m.q3, m.q4) in quats, f"quaternion {m.q1, m.q2, m.q3, m.q4}")
        elif ty == "GLOBAL_POSITION_INT":
            check(m.lat in lats, f"GLOBAL_POSITION_INT lat {m.lat}")
            check(m.alt in alts, f"GLOBAL_POSITION_INT alt {m.alt} (MSL via the fix's geoid) not in {sorted(alts)[:3]}")
        elif ty == "GPS_RAW_INT":
            g = gnss[-1]
            check(m.lat == int(round(g["lat_deg"] * 1e7)) and m.satellites_visible == g["num_sv"]
                  and m.h_acc == int(round(g["hacc_m"] * 1000)) and m.fix_type == 3
                  and m.alt_ellipsoid == int(round(g["height_ellipsoid_m"] * 1000)),
                  f"GPS_RAW_INT {m}")
        elif ty == "EKF_STATUS_REPORT" and t < fresh_end - 0.05:
            want = (mav2.EKF_ATTITUDE | mav2.EKF_VELOCITY_HORIZ | mav2.EKF_VELOCITY_VERT
                    | mav2.EKF_POS_HORIZ_REL | mav2.EKF_POS_HORIZ_ABS | mav2.EKF_POS_VERT_ABS)
            check(m.flags == want, f"EKF_STATUS_REPORT flags {m.flags:#x} while fresh")
            tr = navs[-1]["test_ratios"]["gnss_pos"]
            check(abs(m.pos_horiz_variance - math.sqrt(tr)) < 1e-6, f"pos_horiz_variance {m.pos_horiz_variance}")
        elif ty == "NAMED_VALUE_FLOAT" and m.name == "tr_gnss_p":
            check(abs(m.value - navs[-1]["test_ratios"]["gnss_pos"]) < 1e-6, f"NAMED_VALUE_FLOAT {m.value}")
    for t, m in got["ap"]:
        ty = m.get_type()
        if ty == "GPS_INPUT" and t < fresh_end - 0.05:
            n = navs[-1]
            check(m.fix_type == 3 and m.lat in lats and m.ignore_flags == 0
                  and abs(m.horiz_accuracy - math.hypot(*n["sigma"]["pos_ned_m"][:2])) < 1e-5
                  and any(abs(m.alt - (x["height_m"] - geoid)) < 1e-3 for x in navs)
                  and m.satellites_visible == gnss[-1]["num_sv"] and m.yaw == int(round(n["yaw_deg"] * 100)),
                  f"GPS_INPUT while fresh {m}")
        elif ty == "ODOMETRY":
            n = navs[-1]
            s = n["sigma"]["pos_ned_m"]
            check(m.frame_id == mav2.MAV_FRAME_LOCAL_FRD and m.child_frame_id == mav2.MAV_FRAME_BODY_FRD
                  and m.estimator_type == mav2.MAV_ESTIMATOR_TYPE_GPS_INS
                  and abs(m.pose_covariance[0] - s[0] ** 2) < 1e-5 and abs(m.pose_covariance[6] - s[1] ** 2) < 1e-5
                  and abs(m.pose_covariance[11] - s[2] ** 2) < 1e-5 and m.quality == 100,
                  f"ODOMETRY {m}")
            check(t <= fresh_end + 0.15, f"ODOMETRY at {t:.2f} s after the input stopped at {fresh_end:.2f} s")

    # Staleness.
    lost_at = fresh_end + a.timeout_ms / 1000.0
    for role in got:
        for t, m in got[role]:
            if m.get_type() in ("ATTITUDE", "ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT", "NAMED_VALUE_FLOAT",
                                "GPS_INPUT", "ODOMETRY") and t > lost_at + 0.15:
                fails.append(f"{m.get_type()} at {t:.2f} s, navigation lost at {lost_at:.2f} s")
                break
    texts = [(t, m.severity, m.text) for r in got for t, m in got[r] if m.get_type() == "STATUSTEXT"]
    check(any("navigation stale" in x for _, _, x in texts), f"no stale STATUSTEXT: {texts}")
    check(any("navigation lost" in x and s == mav2.MAV_SEVERITY_CRITICAL for _, s, x in texts),
          f"no lost STATUSTEXT: {texts}")
    check(any("selected" in x for _, _, x in texts), f"no switch STATUSTEXT: {texts}")
    hb_late = [m.system_status for t, m in got["gcs"] if m.get_type() == "HEARTBEAT" and t > lost_at + 0.1]
    check(hb_late and all(s == mav2.MAV_STATE_EMERGENCY for s in hb_late), f"heartbeats after the loss: {hb_late}")
    stale_gpi = [m.fix_type for t, m in got["ap"] if m.get_type() == "GPS_INPUT" and fresh_end + 0.15 < t < lost_at - 0.05]
    check(stale_gpi and all(f == mav2.GPS_FIX_TYPE_NO_FIX for f in stale_gpi), f"GPS_INPUT while stale: {stale_gpi}")

    print(json.dumps({"counts": {r: len(got[r]) for r in got}, "types": types, "rates_hz": measured,
                      "statustext": [x for _, _, x in texts], "failures": fails}))
    return 1 if fails else 0


if __name__ == "__main__":
    sys.exit(main())
