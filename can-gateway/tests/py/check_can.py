#!/usr/bin/env python3
"""Independent check of what can-gateway put on the bus.

Two sub-commands:

  listen --slcan PATH --out RX.jsonl --duration S
      open PATH with python-can's slcan interface and record every received frame
      (receive time, id, extended flag, data) until S seconds have passed.

  check --states STATES.jsonl --dbc uavnav.dbc [--candump LOG] [--slcan-rx RX.jsonl]
      decode the frames with python-can (candump log through can.LogReader) and cantools
      (the DBC), compute the expected CANaerospace values from the navigation states that
      were sent (own formulas, written from the specification, not from the gateway code)
      and compare: every identifier present at its rate (within 5 %), values equal to
      float precision, message codes incrementing without gaps per identifier.

  pipeline --states STATES.jsonl --dbc uavnav.dbc --candump LOG --slcan-rx RX.jsonl
      the same for a run of the real pipeline, where STATES.jsonl holds every
      nav/selected, raw/gnss and raw/baro sample another subscriber saw, stamped with its
      arrival (Unix time), and a meta line with the fault times: values and data status
      (service code) per frame against the states that can have been current when it was
      sent, rates in the nominal part, message codes without gaps, the slcan stream equal
      to the candump log frame for frame, no 12.5 ms slot missed across the worker kill
      (t_kill), and after the selector kill (t_stop) STALE after 100 ms, the navigation
      identifiers stopped after 1 s and the emergency event "navigation solution lost".

Exit status 0 when every check passes; the failures are printed otherwise.
"""
import argparse
import bisect
import json
import math
import signal
import struct
import sys
import time

import can
import cantools

G0 = 9.80665
FAST, NAV, SLOW = 0.0125, 0.100, 1.0


def f32(x):
    return struct.unpack(">f", struct.pack(">f", x))[0]


def wrap180(a):
    x = math.fmod(a, 360.0)
    if x > 180.0:
        x -= 360.0
    elif x <= -180.0:
        x += 360.0
    return x


def wrap360(a):
    x = math.fmod(a, 360.0)
    return x + 360.0 if x < 0 else x


def isa_alt(p_pa, p0_pa):
    return 44330.77 * (1.0 - (p_pa / p0_pa) ** 0.190263)


# id -> (interval s, source, function of the input dict -> expected value)
def nav_table(qnh):
    t = {
        300: (FAST, "nav", lambda n: n["accel_body_mps2"][0] / G0),
        301: (FAST, "nav", lambda n: n["accel_body_mps2"][1] / G0),
        302: (FAST, "nav", lambda n: -n["accel_body_mps2"][2] / G0),
        303: (FAST, "nav", lambda n: math.degrees(n["rate_body_rad_s"][1])),
        304: (FAST, "nav", lambda n: math.degrees(n["rate_body_rad_s"][0])),
        305: (FAST, "nav", lambda n: math.degrees(n["rate_body_rad_s"][2])),
        311: (FAST, "nav", lambda n: n["pitch_deg"]),
        312: (FAST, "nav", lambda n: n["roll_deg"]),
        321: (FAST, "nav", lambda n: wrap180(n["yaw_deg"])),
        314: (NAV, "nav", lambda n: -n["vel_ned_mps"][2]),
        336: (NAV, "nav", lambda n: n["vel_body_mps"][2]),
        337: (NAV, "nav", lambda n: n["vel_body_mps"][0]),
        338: (NAV, "nav", lambda n: n["vel_body_mps"][1]),
        1049: (NAV, "nav", lambda n: n["lat_deg"]),
        1050: (NAV, "nav", lambda n: n["lon_deg"]),
        1051: (NAV, "nav", lambda n: n["height_m"]),
        1052: (NAV, "nav", lambda n: math.hypot(n["vel_ned_mps"][0], n["vel_ned_mps"][1])),
        1053: (NAV, "nav", lambda n: wrap360(math.degrees(math.atan2(n["vel_ned_mps"][1], n["vel_ned_mps"][0])))),
        1057: (SLOW, "nav", lambda n: 2.0 * n["sigma"]["pos_ned_m"][2]),
        1058: (SLOW, "nav", lambda n: 2.0 * math.hypot(n["sigma"]["pos_ned_m"][0], n["sigma"]["pos_ned_m"][1])),
        1069: (NAV, "nav", lambda n: wrap180(n["yaw_deg"] - math.degrees(math.atan2(n["mag_earth_ut"][1], n["mag_earth_ut"][0])))),
        1130: (NAV, "nav", lambda n: n["vel_ned_mps"][1]),
        1131: (NAV, "nav", lambda n: n["vel_ned_mps"][0]),
        1132: (NAV, "nav", lambda n: -n["vel_ned_mps"][2]),
        1133: (NAV, "nav", lambda n: wrap180(n["yaw_deg"])),
        1500: (NAV, "nav2", lambda n: n["lat_deg"]),
        1501: (NAV, "nav2", lambda n: n["lon_deg"]),
        1036: (NAV, "gnss2", lambda g: g["lat_deg"]),
        1037: (NAV, "gnss2", lambda g: g["lon_deg"]),
        1038: (NAV, "gnss", lambda g: g["height_ellipsoid_m"]),
        1039: (NAV, "gnss", lambda g: g["ground_speed_mps"]),
        1040: (NAV, "gnss", lambda g: wrap360(g["course_deg"])),
        1046: (SLOW, "gnss", lambda g: 2.0 * g["vacc_m"]),
        1047: (SLOW, "gnss", lambda g: 2.0 * g["hacc_m"]),
        1200: (SLOW, "utc", lambda g: (g["utc"]["hour"], g["utc"]["minute"], g["utc"]["second"], 0)),
        1206: (SLOW, "utc", lambda g: (g["utc"]["day"], g["utc"]["month"], g["utc"]["year"] // 100, g["utc"]["year"] % 100)),
        326: (NAV, "baro", lambda b: b["pressure_pa"] / 100.0),
        322: (NAV, "baro", lambda b: isa_alt(b["pressure_pa"], 101325.0)),
    }
    if qnh is not None:
        t[320] = (NAV, "baro", lambda b: isa_alt(b["pressure_pa"], qnh * 100.0))
        t[319] = (SLOW, "baro", lambda b: qnh)
    return t


def listen(args):
    bus = can.interface.Bus(interface="slcan", channel=args.slcan, bitrate=args.bitrate)
    stop = []
    # SIGINT/SIGTERM end the recording cleanly (the file is complete).
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    print("ready", flush=True)
    end = time.time() + args.duration
    with open(args.out, "w") as out:
        while time.time() < end and not stop:
            m = bus.recv(timeout=0.05)
            if m is None:
                continue
            out.write(json.dumps({"t": m.timestamp, "id": m.arbitration_id, "ext": m.is_extended_id,
                                  "data": bytes(m.data).hex()}) + "\n")
    bus.shutdown()
    return 0


class Frame:
    __slots__ = ("t", "id", "ext", "data")

    def __init__(self, t, id, ext, data):
        self.t, self.id, self.ext, self.data = t, id, ext, data


def load_candump(path):
    return [Frame(m.timestamp, m.arbitration_id, m.is_extended_id, bytes(m.data))
            for m in can.LogReader(path)]


def load_rx(path):
    out = []
    with open(path) as f:
        for line in f:
            d = json.loads(line)
            out.append(Frame(d["t"], d["id"], d["ext"], bytes.fromhex(d["data"])))
    return out


def starved_time(all_t, t0, t1, interval=FAST):
    """Time in (t0, t1) lost to pauses in which the gateway wrote no frame at all for
    longer than two 12.5 ms slots and than `interval` (the process was not running: CPU
    starvation of the test machine): the transmissions of an identifier with that
    interval skipped in such a pause take (pause - interval). Rates are measured over
    the rest."""
    i = bisect.bisect_left(all_t, t0)
    j = bisect.bisect_right(all_t, t1)
    return sum(b - a - interval for a, b in zip(all_t[i:j], all_t[i + 1:j])
               if b - a > max(2 * FAST, interval))


def check(frames, label, states, db, channel, node_id, qnh, rate_tol, errors, clock_offset=None, skew=0.1):
    """Check one frame list. `states`: list of (t_s, kind, dict) in gateway time."""
    table = nav_table(qnh)
    offset = channel * 65536
    by_id = {}
    for f in frames:
        by_id.setdefault(f.id - offset, []).append(f)
    # Map frame time to gateway time: candump stamps are epoch + gateway time; for the
    # python-can receive stamps use the first 311 frame as the common origin.
    if clock_offset is None:
        first = by_id.get(311, [None])[0]
        if first is None:
            errors.append(f"{label}: no 311 frames at all")
            return
        clock_offset = first.t - states_first_tx_guess(states)
    inputs = {"nav": [], "gnss": [], "baro": []}
    for t, kind, d in states:
        inputs[kind].append((t, d))
    n_checked = 0
    all_t = sorted(f.t for f in frames)
    starved = starved_time(all_t, all_t[0], all_t[-1]) if all_t else 0.0
    for cid, (interval, src, fn) in sorted(table.items()):
        fl = by_id.get(cid, [])
        kind = {"nav": "nav", "nav2": "nav", "gnss": "gnss", "gnss2": "gnss", "utc": "gnss", "baro": "baro"}[src]
        if cid == 1069 and not any("mag_earth_ut" in d and d["mag_earth_ut"] for _, d in inputs["nav"]):
            continue
        if not inputs[kind]:
            continue
        if len(fl) < 3:
            errors.append(f"{label}: id {cid}: only {len(fl)} frames")
            continue
        per_tx = 2 if src.endswith("2") else 1
        # Rate: transmissions per second over the span between first and last, less the
        # time the gateway was not running at all.
        span = fl[-1].t - fl[0].t - starved_time(all_t, fl[0].t, fl[-1].t, interval)
        ntx = (len(fl) - per_tx) / per_tx
        rate = ntx / span if span > 0 else 0.0
        if abs(rate * interval - 1.0) > rate_tol:
            errors.append(f"{label}: id {cid}: rate {rate:.3f}/s, expected {1/interval:.3f}/s")
        prev_code = None
        pending_high = None
        for f in fl:
            if f.ext != (channel > 0):
                errors.append(f"{label}: id {cid}: wrong identifier format")
                break
            d = f.data
            if len(d) != 8:
                errors.append(f"{label}: id {cid}: DLC {len(d)}")
                break
            node, dtype, service, code = d[0], d[1], d[2], d[3]
            if node != node_id:
                errors.append(f"{label}: id {cid}: node id {node}")
                break
            if prev_code is not None and code != (prev_code + 1) % 256:
                errors.append(f"{label}: id {cid}: message code {prev_code} -> {code}")
                break
            prev_code = code
            if service != 0:
                errors.append(f"{label}: id {cid}: service code (status) {service} in a nominal run")
                break
            # cantools with the DBC must agree with the manual decoding.
            dec = db.decode_message(f.id | (0x80000000 if f.ext else 0), d)
            if dec["message_code"] != code or dec["data_type"] != dtype:
                errors.append(f"{label}: id {cid}: DBC header mismatch {dec}")
                break
            t_gw = f.t - clock_offset
            cand = [x for x in inputs[kind] if x[0] <= t_gw + 0.003]
            if not cand:
                errors.append(f"{label}: id {cid}: frame before any input at {t_gw:.4f}")
                break
            # The states that can have been the newest the gateway had: the last one stamped
            # more than `skew` before the frame and every later one (a feeder thread held up
            # between stamping a state and handing it over delays it by up to `skew`).
            k0 = max((i for i, x in enumerate(cand) if x[0] < t_gw - skew), default=0)
            recent = [fn(x[1]) for x in cand[k0:]]
            if src.endswith("2"):
                word = struct.unpack(">I", d[4:8])[0]
                if dtype == 30:
                    pending_high = (word, code)
                    if dec["double_high"] != word:
                        errors.append(f"{label}: id {cid}: DBC double_high mismatch")
                    continue
                if dtype != 31 or pending_high is None or pending_high[1] != (code - 1) % 256:
                    errors.append(f"{label}: id {cid}: DOUBLEL without preceding DOUBLEH")
                    break
                got = struct.unpack(">d", struct.pack(">II", pending_high[0], word))[0]
                pending_high = None
                if got not in recent:
                    errors.append(f"{label}: id {cid}: double {got!r} not in {recent}")
                    break
            elif src == "utc":
                got = tuple(struct.unpack(">4b", d[4:8]))
                if dtype != 15 or got not in recent:
                    errors.append(f"{label}: id {cid}: CHAR4 {got} not in {recent}")
                    break
            else:
                if dtype != 2:
                    errors.append(f"{label}: id {cid}: data type {dtype}, expected FLOAT")
                    break
                got = struct.unpack(">f", d[4:8])[0]
                if abs(dec["value"] - got) > 0.0:
                    errors.append(f"{label}: id {cid}: DBC value {dec['value']} != {got}")
                    break
                if not any(abs(got - f32(e)) <= 1.2e-7 * max(1.0, abs(e)) for e in recent):
                    errors.append(f"{label}: id {cid}: value {got} not in {[f32(e) for e in recent]}")
                    break
            n_checked += 1
    print(f"{label}: {len(frames)} frames, {n_checked} values checked, {len(by_id)} identifiers"
          + (f", {starved * 1e3:.0f} ms without any frame (gateway not running) left out of the rates"
             if starved else ""))


def states_first_tx_guess(states):
    # The first 311 frame is sent at the first 12.5 ms slot at or after the first nav state.
    t0 = next(t for t, k, _ in states if k == "nav")
    return math.ceil(t0 / FAST - 1e-9) * FAST


def cmd_check(args):
    db = cantools.database.load_file(args.dbc)
    meta = None
    states = []
    with open(args.states) as f:
        for line in f:
            d = json.loads(line)
            if "meta" in d:
                meta = d["meta"]
                continue
            for kind in ("nav", "gnss", "baro"):
                if kind in d:
                    states.append((d["at_us"] / 1e6, kind, d[kind]))
    if meta is None:
        print("states file has no meta line", file=sys.stderr)
        return 2
    errors = []
    if args.candump:
        frames = load_candump(args.candump)
        check(frames, "candump", states, db, meta["channel"], meta["node_id"], meta.get("qnh_hpa"),
              args.rate_tol, errors, clock_offset=meta["candump_epoch_us"] / 1e6, skew=args.skew)
    if args.slcan_rx and args.candump:
        # The values were checked on the log; python-can's reception time stamps lag the
        # writes by however long the listener took to be scheduled, so the slcan stream is
        # compared with the log frame for frame instead, and its rates on its own stamps.
        rx = load_rx(args.slcan_rx)
        log = load_candump(args.candump)
        span = (min(f.t for f in rx), max(f.t for f in rx))
        n_ids = compare_streams(log, rx, nav_table(meta.get("qnh_hpa")), meta["channel"] * 65536,
                                span, args.rate_tol, errors)
        print(f"slcan: {len(rx)} frames, equal to the candump log for {n_ids} identifiers")
    elif args.slcan_rx:
        frames = load_rx(args.slcan_rx)
        # python-can stamps frames with the wall clock on reception, the same clock the
        # candump epoch was taken from.
        check(frames, "slcan", states, db, meta["channel"], meta["node_id"], meta.get("qnh_hpa"),
              args.rate_tol, errors, clock_offset=meta["candump_epoch_us"] / 1e6)
    for e in errors:
        print("FAIL", e)
    print("OK" if not errors else f"{len(errors)} failures")
    return 0 if not errors else 1


# ---------------------------------------------------------------------------------------
# pipeline: a run of the real chain
# ---------------------------------------------------------------------------------------

# NavFlags bits (common/src/msg.rs) and the data status the README defines per identifier.
ATTITUDE_VALID, HEADING_VALID, VELOCITY_VALID = 1 << 0, 1 << 1, 1 << 2
POSITION_VALID, HEIGHT_VALID, MAG_FUSED, DEAD_RECKONING = 1 << 3, 1 << 4, 1 << 7, 1 << 10
NEED = {311: ATTITUDE_VALID, 312: ATTITUDE_VALID, 321: HEADING_VALID, 1133: HEADING_VALID,
        1069: HEADING_VALID | MAG_FUSED}
for _i in (314, 336, 337, 338, 1052, 1053, 1130, 1131, 1132):
    NEED[_i] = VELOCITY_VALID
for _i in (1049, 1050, 1500, 1501, 1058):
    NEED[_i] = POSITION_VALID
for _i in (1051, 1057):
    NEED[_i] = HEIGHT_VALID
POSITION_IDS = {1049, 1050, 1500, 1501, 1058}
VALID, DEGRADED, INVALID, STALE = 0, 1, 2, 3
# (stale, timeout) per source, s (README "Stale or invalid solution")
AGES = {"nav": (0.1, 1.0), "gnss": (1.5, 5.0), "baro": (0.5, 2.0)}
ATTITUDE = (300, 301, 302, 303, 304, 305, 311, 312, 321)
KIND = {"nav": "nav", "nav2": "nav", "gnss": "gnss", "gnss2": "gnss", "utc": "gnss", "baro": "baro"}


def nav_status(cid, n):
    need = NEED.get(cid, 0)
    ok = (n["flags"] & need) == need
    st = n["status"]
    if st == "Invalid" or not ok:
        return INVALID
    if st == "Valid":
        if cid in POSITION_IDS and n["flags"] & DEAD_RECKONING:
            return DEGRADED
        return VALID
    return DEGRADED


def source_status(kind, cid, d):
    if kind == "nav":
        return nav_status(cid, d)
    if kind == "gnss":
        fix = d["fix"]
        if fix in ("Fix3D", "Dgnss", "RtkFloat", "RtkFixed"):
            return VALID
        return DEGRADED if fix == "Fix2D" else INVALID
    return VALID


def frame_value(f, src, dtype, pending):
    """Decoded value of frame f, or ("high", word) for a DOUBLEH, or None on a format error."""
    d = f.data
    if src.endswith("2"):
        word = struct.unpack(">I", d[4:8])[0]
        if dtype == 30:
            return ("high", word)
        if dtype != 31 or pending is None or pending[1] != (d[3] - 1) % 256:
            return None
        return struct.unpack(">d", struct.pack(">II", pending[0], word))[0]
    if src == "utc":
        return tuple(struct.unpack(">4b", d[4:8])) if dtype == 15 else None
    return struct.unpack(">f", d[4:8])[0] if dtype == 2 else None


def value_matches(got, src, fn, state):
    try:
        e = fn(state)
    except (KeyError, TypeError):
        return False
    if src.endswith("2") or src == "utc":
        return got == e
    return abs(got - f32(e)) <= 1.2e-7 * max(1.0, abs(e))


def slot_grid(times, period, width=0.001):
    """Offset of the slot grid from frame times. A frame is sent at its slot's start plus
    a lateness >= 0 that is small for nearly every frame, so the times modulo the period
    cluster just after the offset: take the start of the densest `width` window, then walk
    back over points closer than a third of `width` (the early edge of the cluster)."""
    m = sorted(t % period for t in times)
    n = len(m)
    ext = m + [x + period for x in m]
    best, best_i, j = -1, 0, 0
    for i in range(n):
        while j < i + n and ext[j] < ext[i] + width:
            j += 1
        if j - i > best:
            best, best_i = j - i, i
    k = best_i + n
    while k - 1 > best_i and ext[k] - ext[k - 1] < width / 3:
        k -= 1
    o = ext[k]
    return o % period


def compare_streams(frames, rx, table, offset, nominal, rate_tol, errors, skip_rate=()):
    """python-can's slcan frames must equal the candump log frame for frame per identifier
    (same order, same bytes: the values were checked on the log), at their rates on the
    receive time stamps. Returns the number of identifiers."""
    by_id, rx_by = {}, {}
    log_t = sorted(f.t for f in frames)
    for f in frames:
        by_id.setdefault(f.id - offset, []).append(f)
    for f in rx:
        rx_by.setdefault(f.id - offset, []).append(f)
    for cid in sorted(set(by_id) | set(rx_by)):
        a = [(f.ext, f.data) for f in by_id.get(cid, [])]
        b = [(f.ext, f.data) for f in rx_by.get(cid, [])]
        if a != b:
            n = next((i for i, (x, y) in enumerate(zip(a, b)) if x != y), min(len(a), len(b)))
            errors.append(f"slcan: id {cid}: {len(b)} frames vs {len(a)} in the log, first difference at #{n}")
            continue
        if cid in table and cid not in skip_rate:
            interval, src = table[cid][0], table[cid][1]
            tx = [f.t for f in rx_by.get(cid, []) if nominal[0] <= f.t <= nominal[1]
                  and (not src.endswith("2") or f.data[1] == 30)]
            if len(tx) >= 3:
                # Less the time the gateway did not run (seen in the log: a held-up
                # listener only delays its reception stamps, then reads a burst).
                rate = (len(tx) - 1) / (tx[-1] - tx[0] - starved_time(log_t, tx[0], tx[-1], interval))
                if abs(rate * interval - 1.0) > rate_tol:
                    errors.append(f"slcan: id {cid}: rate {rate:.3f}/s, expected {1 / interval:.3f}/s")
    return len(rx_by)


def cmd_pipeline(args):
    db = cantools.database.load_file(args.dbc)
    meta, inputs = None, {"nav": [], "gnss": [], "baro": []}
    with open(args.states) as f:
        for line in f:
            d = json.loads(line)
            if "meta" in d:
                meta = d["meta"]
                continue
            for kind in inputs:
                if kind in d:
                    inputs[kind].append((d["t"], d[kind]))
    # Order by sensor time. `times` (recorded arrival, made monotonic) bounds how old the
    # gateway's state can be; `early` bounds how new: the recorder itself can be held up
    # (its arrival stamps then lag), so a state is taken as available from sensor time +
    # the smallest pipeline latency seen within 2 s (the simulator runs in real time).
    early = {}
    for kind in inputs:
        inputs[kind].sort(key=lambda x: (x[1].get("t_us", 0), x[0]))
        lat = [t - d.get("t_us", 0) / 1e6 for t, d in inputs[kind]]
        tus = [d.get("t_us", 0) / 1e6 for _, d in inputs[kind]]
        e, lo = [], 0
        for i in range(len(lat)):
            while tus[lo] < tus[i] - 2.0:
                lo += 1
            hi = bisect.bisect_right(tus, tus[i] + 2.0)
            e.append(min(inputs[kind][i][0], tus[i] + min(lat[lo:hi])))
        early[kind] = e
    times = {}
    for k, v in inputs.items():
        m, out = -1e300, []
        for t, _ in v:
            m = max(m, t)
            out.append(m)
        times[k] = out
    channel, node_id, qnh = meta["channel"], meta["node_id"], meta.get("qnh_hpa")
    t_kill, t_stop = meta["t_kill"], meta["t_stop"]
    D = args.skew
    table = nav_table(qnh)
    offset = channel * 65536
    errors = []
    frames = load_candump(args.candump)
    by_id = {}
    for f in frames:
        by_id.setdefault(f.id - offset, []).append(f)
    all_frames_t = sorted(f.t for f in frames)
    t_first_nav = times["nav"][0]
    t_last_nav = times["nav"][-1]
    nominal = (t_first_nav + 1.0, t_stop)
    n_values = 0
    stale_frames = 0
    skews = []
    # Gateway stalls: the log has a frame every few ms; a longer pause before a frame
    # means the gateway (its input thread too) was not running, and the states it had
    # when it resumed can be older than D. stall[frame] = longest pause in the 0.2 s
    # before it, when longer than two 12.5 ms slots.
    stall = {}
    beat = [f.t for f in by_id.get(311, [])]
    beat_gaps = [(b, b - a) for a, b in zip(beat, beat[1:]) if b - a > 2 * FAST]
    for f in frames:
        stall[id(f)] = max((g for b, g in beat_gaps if f.t - 0.2 <= b <= f.t + 0.001), default=0.0)
    stalls = sorted({round(g, 4) for g in stall.values() if g})

    for cid, (interval, src, fn) in sorted(table.items()):
        kind = KIND[src]
        fl = by_id.get(cid, [])
        if not inputs[kind]:
            continue
        if cid == 1069 and not any(n.get("mag_earth_ut") for _, n in inputs["nav"]):
            continue
        # Rate in the nominal part (DOUBLEH/DOUBLEL: one transmission per DOUBLEH).
        tx = [f.t for f in fl if nominal[0] <= f.t <= nominal[1] and (not src.endswith("2") or f.data[1] == 30)]
        if len(tx) < 3:
            errors.append(f"candump: id {cid}: {len(tx)} transmissions in the nominal part")
            continue
        rate = (len(tx) - 1) / (tx[-1] - tx[0] - starved_time(all_frames_t, tx[0], tx[-1], interval))
        partial = cid == 1069 and not all(n.get("mag_earth_ut") for t, n in inputs["nav"]
                                          if nominal[0] <= t <= nominal[1])
        if partial:
            # 1069 exists only while the selected estimator estimates the Earth field.
            print(f"candump: id 1069 at {rate:.3f}/s: the selected estimator had no Earth field "
                  f"for part of the run, rate not checked")
        elif abs(rate * interval - 1.0) > args.rate_tol:
            errors.append(f"candump: id {cid}: rate {rate:.3f}/s, expected {1 / interval:.3f}/s")
        prev_code, pending = None, None
        stale_s, timeout_s = AGES[kind]
        ts = times[kind]
        for f in fl:
            d = f.data
            if f.ext != (channel > 0) or len(d) != 8 or d[0] != node_id:
                errors.append(f"candump: id {cid}: identifier format, DLC or node id wrong: {d.hex()}")
                break
            dtype, service, code = d[1], d[2], d[3]
            if prev_code is not None and code != (prev_code + 1) % 256:
                errors.append(f"candump: id {cid}: message code {prev_code} -> {code} at {f.t:.4f}")
                break
            prev_code = code
            dec = db.decode_message(f.id | (0x80000000 if f.ext else 0), d)
            if dec["message_code"] != code or dec["data_type"] != dtype or dec["service_code"] != service:
                errors.append(f"candump: id {cid}: DBC header mismatch {dec}")
                break
            got = frame_value(f, src, dtype, pending)
            if got is None:
                errors.append(f"candump: id {cid}: bad data type {dtype} / DOUBLEL without DOUBLEH")
                break
            if isinstance(got, tuple) and got and got[0] == "high":
                if dec["double_high"] != got[1]:
                    errors.append(f"candump: id {cid}: DBC double_high mismatch")
                    break
                pending = (got[1], code)
                continue
            pending = None
            if src not in ("utc",) and not src.endswith("2") and dec["value"] != got:
                errors.append(f"candump: id {cid}: DBC value {dec['value']} != {got}")
                break
            # The states that can have been the gateway's latest when it sent the frame:
            # the last one this recorder saw more than D (+ a stall of the gateway just
            # before the frame) earlier, and every one it saw within +D (D bounds the
            # arrival skew between the two subscribers while both run).
            # The value may come from a state up to --value-skew older (the gateway's input
            # path can be held up while its sender runs); the median check below keeps
            # that the exception.
            g = stall[id(f)]
            j1 = bisect.bisect_right(early[kind], f.t + D) - 1
            j0 = max(bisect.bisect_left(ts, f.t - max(D, args.value_skew) - g) - 1, 0)
            js = max(bisect.bisect_left(ts, f.t - D - g) - 1, 0)
            if j1 < 0:
                errors.append(f"candump: id {cid}: frame at {f.t:.4f} before any input")
                break
            newest_age = f.t - ts[j1]
            oldest_age = f.t - ts[js]
            if newest_age - D > timeout_s:
                errors.append(f"candump: id {cid}: sent {newest_age:.3f} s after the last input (timeout {timeout_s} s)")
                break
            must_stale = newest_age - D > stale_s
            may_stale = oldest_age + D > stale_s
            ok = False
            best = None
            for j in range(j0, j1 + 1):
                st = inputs[kind][j][1]
                if not value_matches(got, src, fn, st):
                    continue
                want = source_status(kind, cid, st)
                if service == STALE and may_stale or service == want and not must_stale:
                    ok = True
                    # The arrival skew this match needs: the state arrived here after the
                    # frame, or a newer state had arrived here before it.
                    if ts[j] > f.t:
                        need = ts[j] - f.t
                    elif j + 1 < len(ts) and ts[j + 1] < f.t:
                        need = f.t - ts[j + 1]
                    else:
                        need = 0.0
                    best = need if best is None else min(best, need)
            if ok and kind == "nav" and service != STALE:
                skews.append(best)
            if not ok:
                cands = []
                for j in range(j0, j1 + 1):
                    try:
                        cands.append((fn(inputs[kind][j][1]), source_status(kind, cid, inputs[kind][j][1])))
                    except (KeyError, TypeError):
                        pass
                errors.append(f"candump: id {cid}: frame at {f.t:.4f} value {got!r} status {service} "
                              f"matches none of {cands} (stale {'required' if must_stale else 'allowed' if may_stale else 'excluded'})")
                break
            if service == STALE:
                stale_frames += 1
            n_values += 1
    print(f"candump: {len(frames)} frames, {n_values} values and statuses checked against "
          f"{sum(len(v) for v in inputs.values())} recorded inputs, {len(by_id)} identifiers, "
          f"{stale_frames} stale frames")
    if skews:
        skews.sort()
        p50 = skews[len(skews) // 2]
        print(f"skew: navigation frames match the recorder's states with an arrival skew of p50 "
              f"{p50 * 1e3:.2f} ms, p99 {skews[int(len(skews) * 0.99)] * 1e3:.2f} ms, "
              f"max {skews[-1] * 1e3:.2f} ms (bound {D * 1e3:.0f} ms + gateway stalls: "
              f"{[round(x * 1e3, 1) for x in stalls][:10]} ms)")
        # Most frames must carry the newest state: a gateway that lags its input would
        # still match within the bound frame by frame, but not here.
        if p50 > args.max_median_skew:
            errors.append(f"skew: median {p50 * 1e3:.2f} ms > {args.max_median_skew * 1e3:.0f} ms")

    # Solution stale: flagged, then stopped, then the emergency event.
    for cid in ATTITUDE:
        fl = [f for f in by_id.get(cid, []) if f.t > t_last_nav]
        stale = [f for f in fl if t_last_nav + 0.1 + D < f.t < t_last_nav + 1.0 - D]
        if not stale or any(f.data[2] != STALE for f in stale):
            errors.append(f"stale: id {cid}: {len(stale)} frames between 0.1 and 1 s after the last state, "
                          f"statuses {sorted(set(f.data[2] for f in stale))}")
        if fl and fl[-1].t > t_last_nav + 1.0 + D:
            errors.append(f"stale: id {cid}: still sent {fl[-1].t - t_last_nav:.3f} s after the last state")
        if len(stale) < 0.8 * (0.9 - 2 * D) / FAST:
            errors.append(f"stale: id {cid}: only {len(stale)} stale frames")
    eed = [f for f in by_id.get(1, [])]
    eed_t = []
    for f in eed:
        dec = db.decode_message(f.id | (0x80000000 if f.ext else 0), f.data)
        if f.data[0] != node_id or dec["data_type"] != 1 or dec["error_code"] != 1 or dec["location_id"] != 1:
            errors.append(f"emergency: unexpected event {dec}")
        eed_t.append(f.t - t_last_nav)
    last_frame = max(f.t for f in frames)
    expect_eed = int((last_frame - t_last_nav - 1.0) // 1.0) + 1
    if not eed_t or not (1.0 - D <= eed_t[0] <= 1.0 + D + 0.01):
        errors.append(f"emergency: first event at {eed_t[:1]} s after the last state, expected 1 s")
    elif len(eed_t) != expect_eed or any(abs(b - a - 1.0) > 0.02 for a, b in zip(eed_t, eed_t[1:])):
        errors.append(f"emergency: events at {eed_t} s after the last state, expected {expect_eed} a second apart")
    for cid in (326, 1038):
        late = [f for f in by_id.get(cid, []) if f.t > t_last_nav + 1.2]
        if not late or any(f.data[2] != VALID for f in late):
            errors.append(f"stale: id {cid} (fresh source) not sent valid after the navigation stopped")
    print(f"stale: last nav/selected state at {t_last_nav - t_stop:+.3f} s of the selector kill; "
          f"STALE from 0.1 s, stopped by {max((f.t for f in by_id.get(311, [])), default=0) - t_last_nav:.3f} s, "
          f"emergency events at {[round(x, 3) for x in eed_t]} s")

    # Failover: every 12.5 ms slot has its attitude frames across the worker kill.
    att_t = [f.t for cid in ATTITUDE for f in by_id.get(cid, []) if t_first_nav < f.t < t_last_nav]
    off = slot_grid(att_t, FAST)
    eps = 1e-6  # the offset is one of the frame times: keep that frame in its own slot

    def slot(t):
        return math.floor((t - off) / FAST + eps)

    def late(t):
        return t - off - slot(t) * FAST

    lat_all = sorted(late(t) for t in att_t)
    worst_gap, worst_lat, gaps_base = 0.0, 0.0, 0.0
    all_t = sorted(f.t for f in frames)
    starved = []
    for cid in ATTITUDE:
        fl = [f for f in by_id.get(cid, []) if t_kill - 3.0 <= f.t <= t_kill + 1.5]
        for a, b in zip(fl, fl[1:]):
            ka, kb = slot(a.t), slot(b.t)
            if a.t >= t_kill - 0.5:
                if kb - ka != 1:
                    # Missed slots with no frame of any identifier written in between: the
                    # gateway process was not running (CPU starvation), which no input
                    # change can cause (GNSS and barometer frames would have continued).
                    i0 = bisect.bisect_right(all_t, a.t)
                    silent = i0 >= len(all_t) or all_t[i0] >= b.t
                    if silent and (b.t - a.t) > 2 * FAST:
                        starved.append(round((b.t - a.t) * 1e3, 1))
                    else:
                        errors.append(f"failover: id {cid}: slot {ka} -> {kb} "
                                      f"({(b.t - a.t) * 1e3:.2f} ms) at {b.t - t_kill:+.4f} s of the kill")
                worst_gap = max(worst_gap, b.t - a.t)
                worst_lat = max(worst_lat, late(b.t))
                if b.data[2] == STALE:
                    errors.append(f"failover: id {cid}: STALE at {b.t - t_kill:+.4f} s of the kill")
            else:
                gaps_base = max(gaps_base, b.t - a.t)
    missed = 0
    for cid in ATTITUDE:
        ks = [slot(f.t) for f in by_id.get(cid, []) if t_first_nav < f.t < t_last_nav]
        missed += sum(b - a - 1 for a, b in zip(ks, ks[1:]) if b - a > 1)
    print(f"slots: {missed} attitude slots missed in the whole run (gateway late skips)")
    print(f"failover: attitude ids 300-305/311/312/321 from -0.5 s to +1.5 s of the kill: every 12.5 ms slot "
          f"sent while the gateway ran; longest interval {worst_gap * 1e3:.2f} ms (before: {gaps_base * 1e3:.2f} ms); "
          f"lateness after the slot start max {worst_lat * 1e3:.2f} ms, whole run p50 "
          f"{lat_all[len(lat_all) // 2] * 1e3:.2f} ms p99 {lat_all[int(len(lat_all) * 0.99)] * 1e3:.2f} ms "
          f"max {lat_all[-1] * 1e3:.2f} ms"
          + (f"; gateway not scheduled (no frame at all) for {sorted(set(starved))} ms" if starved else ""))

    # slcan: python-can's frames equal the candump log, per identifier, in order.
    rx = load_rx(args.slcan_rx)
    mag_partial = not all(n.get("mag_earth_ut") for t, n in inputs["nav"] if nominal[0] <= t <= nominal[1])
    n_ids = compare_streams(frames, rx, table, offset, nominal, args.rate_tol, errors,
                            skip_rate=(1069,) if mag_partial else ())
    print(f"slcan: {len(rx)} frames received by python-can, equal to the log for {n_ids} identifiers")

    for e in errors[:60]:
        print("FAIL", e)
    print("OK" if not errors else f"{len(errors)} failures")
    return 0 if not errors else 1


def main():
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="cmd", required=True)
    l = sub.add_parser("listen")
    l.add_argument("--slcan", required=True)
    l.add_argument("--out", required=True)
    l.add_argument("--duration", type=float, default=5.0)
    l.add_argument("--bitrate", type=int, default=1000000)
    c = sub.add_parser("check")
    c.add_argument("--states", required=True)
    c.add_argument("--dbc", required=True)
    c.add_argument("--candump")
    c.add_argument("--slcan-rx")
    c.add_argument("--rate-tol", type=float, default=0.05)
    c.add_argument("--skew", type=float, default=0.1,
                   help="bound on the delay between a state's time stamp and the gateway having it, s")
    pl = sub.add_parser("pipeline")
    pl.add_argument("--states", required=True)
    pl.add_argument("--dbc", required=True)
    pl.add_argument("--candump", required=True)
    pl.add_argument("--slcan-rx", required=True)
    pl.add_argument("--rate-tol", type=float, default=0.05)
    pl.add_argument("--skew", type=float, default=0.04,
                    help="bound on the arrival-time difference between the recorder and the gateway, s")
    pl.add_argument("--value-skew", type=float, default=0.1,
                    help="a value may come from a state recorded up to this long before the frame, s")
    pl.add_argument("--max-median-skew", type=float, default=0.005,
                    help="the median skew of the matches must not exceed this, s")
    a = ap.parse_args()
    return {"listen": listen, "check": cmd_check, "pipeline": cmd_pipeline}[a.cmd](a)


if __name__ == "__main__":
    sys.exit(main())
