#!/usr/bin/env python3
"""Independent check of uavnav's NMEA output with pynmea2.

Input: a file of sentences as the console wrote them, and a JSON file with the navigation
states they were made from. Every sentence must parse with a correct checksum, be at most
82 characters, and the decoded values must match the states. Epochs start with $PSRFEPE.
"""
import json
import sys

import pynmea2


def close(a, b, tol, what):
    assert abs(float(a) - float(b)) <= tol, (what, a, b)


def main(sentences_path, states_path):
    states = json.load(open(states_path))
    text = open(sentences_path, newline="").read()
    assert text.endswith("\r\n")
    lines = [l for l in text.split("\r\n") if l]
    epochs, cur = [], []
    for l in lines:
        assert len(l) + 2 <= 82, l
        if l.startswith("$PSRFEPE") and cur:
            epochs.append(cur)
            cur = []
        cur.append(l)
    epochs.append(cur)
    assert len(epochs) == len(states), f"{len(epochs)} epochs vs {len(states)} states"
    n = 0
    for ep, st in zip(epochs, states):
        seen = []
        for l in ep:
            msg = pynmea2.parse(l, check=True)  # raises on a bad checksum
            n += 1
            t = getattr(msg, "sentence_type", None) or type(msg).__name__
            if l.startswith("$PSRF"):
                t = "SRF"  # pynmea2 knows the SiRF manufacturer, not EPE's fields
            seen.append(t)
            v = st["valid"]
            if t == "GGA":
                if v:
                    close(msg.latitude, st["lat_deg"], 1e-6, "lat")
                    close(msg.longitude, st["lon_deg"], 1e-6, "lon")
                    close(float(msg.altitude) + float(msg.geo_sep), st["h_m"], 0.11, "h")
                    assert int(msg.gps_qual) in (1, 6)
                else:
                    assert int(msg.gps_qual) == 0 and msg.lat == "" and msg.altitude is None
            elif t == "RMC":
                assert msg.status == ("A" if v else "V")
                assert msg.datestamp.isoformat() == st["date"], (msg.datestamp, st["date"])
                if v:
                    close(msg.spd_over_grnd, st["speed_kn"], 0.006, "kn")
                    close(msg.true_course, st["track_deg"], 0.051, "track")
                else:
                    assert msg.lat == "" and msg.spd_over_grnd is None
            elif t == "VTG":
                if v:
                    close(msg.spd_over_grnd_kmph, st["speed_mps"] * 3.6, 0.0051, "kmh")
            elif t == "HDT":
                assert v
                close(msg.heading, st["yaw_deg"], 0.051, "hdt")
            elif t == "XDR":
                assert v
                close(msg.data[1], st["pitch_deg"], 0.051, "xdr pitch")
                close(msg.data[5], st["roll_deg"], 0.051, "xdr roll")
            elif t == "ASHRATT":
                assert v
                close(msg.true_heading, st["yaw_deg"], 0.0051, "pashr heading")
                close(msg.roll, st["roll_deg"], 0.0051, "pashr roll")
                close(msg.pitch, st["pitch_deg"], 0.0051, "pashr pitch")
                assert int(msg.imu_status) == 1
            elif t == "GST":
                if v:
                    close(msg.std_dev_latitude, st["sigma_pos_ned_m"][0], 0.0051, "gst lat")
                    close(msg.std_dev_longitude, st["sigma_pos_ned_m"][1], 0.0051, "gst lon")
                    close(msg.std_dev_altitude, st["sigma_pos_ned_m"][2], 0.0051, "gst alt")
                else:
                    assert msg.std_dev_latitude is None
            elif t == "ZDA":
                assert "%04d-%02d-%02d" % (msg.year, msg.month, msg.day) == st["date"]
            elif t == "GSA":
                assert msg.mode_fix_type == ("3" if v else "1")
        need = ["SRF", "RMC", "VTG", "GSA", "ZDA", "GST", "GGA"]
        if st["valid"]:
            need = ["SRF", "RMC", "VTG", "GSA", "ZDA", "ASHRATT", "HDT", "GST", "GGA", "XDR"]
        got = [x for x in seen if x in need]
        assert got == need, (got, need, ep)
    print(f"ok: {n} sentences in {len(epochs)} epochs parsed and matched")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
