#!/usr/bin/env python3
"""Zenoh probe for the deployment tests (eclipse-zenoh, an independent Zenoh client).

Reads one JSON request per line on stdin, answers one JSON line on stdout. Sessions and
the objects declared on them are kept by name so a test can open, declare, count and close
them in any order. Requests (`op`):

  open      name, config (file), [login "user:password"], [set {path: json5}]
            -> ok, zid, routers (zids of the routers the client is connected to)
  close     name
  sub       name, session, key            count samples (per key) from now on
  count     name  -> counts {key: n}, times {key: [first_s, last_s]}, max_gap_s {key: s},
                     age_s {key: [last, max since the previous count]}: arrival (wall clock)
                     minus the sample's Zenoh timestamp (set where it was published)
  published name, key, from_unix_s, to_unix_s
                  -> n: samples of `key` received so far whose Zenoh timestamp (when
                     published) lies in [from, to] — a rate that a stall at the end of
                     the interval does not cut short, if the caller waits for the stall
  put       session, key, n, [payload], [period_s]
  queryable name, session, key, [reply]   answers every query with `reply`
  get       session, key, [payload], [timeout_s] -> replies [{key, ok, payload}]
  token     name, session, key            declare a liveliness token
  lget      session, key, [timeout_s]     -> keys of the liveliness tokens seen
  undeclare name                          drop a subscriber, queryable or token
  http      method, url, [body]           -> status, body (for the monitor's HTTP API)
"""

import json
import sys
import threading
import time
import urllib.error
import urllib.request

import zenoh

sessions = {}
objects = {}
counters = {}
lock = threading.Lock()
T0 = time.monotonic()


class Counter:
    def __init__(self):
        self.counts = {}
        self.first = {}
        self.last = {}
        self.max_gap = {}
        self.age = {}
        self.stamps = {}

    def on(self, sample):
        k = str(sample.key_expr)
        now = time.monotonic() - T0
        age = None
        stamp = None
        if sample.timestamp is not None:
            stamp = sample.timestamp.get_time().timestamp()
            age = time.time() - stamp
        with lock:
            if stamp is not None:
                self.stamps.setdefault(k, []).append(stamp)
            if age is not None:
                last_max = self.age.get(k, (age, age))[1]
                self.age[k] = (age, max(age, last_max))
            self.counts[k] = self.counts.get(k, 0) + 1
            if k in self.last:
                self.max_gap[k] = max(self.max_gap.get(k, 0.0), now - self.last[k])
            else:
                self.first[k] = now
            self.last[k] = now

    def report(self):
        with lock:
            r = {
                "counts": dict(self.counts),
                "times": {k: [self.first[k], self.last[k]] for k in self.counts},
                "max_gap_s": dict(self.max_gap),
                "age_s": {k: list(v) for k, v in self.age.items()},
                "now_s": time.monotonic() - T0,
            }
            # The maximum age restarts at every report.
            self.age = {k: (v[0], v[0]) for k, v in self.age.items()}
            return r


def op_open(r):
    c = zenoh.Config.from_file(r["config"])
    if "login" in r:
        user, _, password = r["login"].partition(":")
        c.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
        c.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    for path, value in r.get("set", {}).items():
        c.insert_json5(path, value)
    s = zenoh.open(c)
    sessions[r["name"]] = s
    return {"zid": str(s.zid()), "routers": [str(z) for z in s.info.routers_zid()]}


def op_close(r):
    s = sessions.pop(r["name"])
    s.close()
    return {}


def op_sub(r):
    c = Counter()
    counters[r["name"]] = c
    objects[r["name"]] = sessions[r["session"]].declare_subscriber(r["key"], c.on)
    return {}


def op_count(r):
    return counters[r["name"]].report()


def op_published(r):
    c = counters[r["name"]]
    lo, hi = r["from_unix_s"], r["to_unix_s"]
    with lock:
        n = sum(1 for t in c.stamps.get(r["key"], []) if lo <= t <= hi)
    return {"n": n}


def op_put(r):
    s = sessions[r["session"]]
    for _ in range(int(r.get("n", 1))):
        s.put(r["key"], r.get("payload", "probe"))
        time.sleep(float(r.get("period_s", 0.01)))
    return {}


def op_queryable(r):
    reply = r.get("reply", "fake")

    def on_query(q):
        q.reply(q.key_expr, reply)

    objects[r["name"]] = sessions[r["session"]].declare_queryable(r["key"], on_query)
    return {}


def text(payload):
    return bytes(payload.to_bytes()).decode("utf-8", errors="replace")


def op_get(r):
    s = sessions[r["session"]]
    out = []
    kw = {"timeout": float(r.get("timeout_s", 2.0))}
    if "payload" in r:
        kw["payload"] = r["payload"]
    for rep in s.get(r["key"], **kw):
        if rep.ok is not None:
            out.append({"key": str(rep.ok.key_expr), "ok": True,
                        "payload": text(rep.ok.payload)})
        else:
            out.append({"key": "", "ok": False, "payload": text(rep.err.payload)})
    return {"replies": out}


def op_token(r):
    objects[r["name"]] = sessions[r["session"]].liveliness().declare_token(r["key"])
    return {}


def op_lget(r):
    s = sessions[r["session"]]
    keys = []
    for rep in s.liveliness().get(r["key"], timeout=float(r.get("timeout_s", 2.0))):
        if rep.ok is not None:
            keys.append(str(rep.ok.key_expr))
    return {"keys": sorted(keys)}


def op_undeclare(r):
    objects.pop(r["name"]).undeclare()
    return {}


def op_http(r):
    data = r.get("body")
    req = urllib.request.Request(r["url"], method=r.get("method", "GET"),
                                 data=data.encode() if data is not None else None,
                                 headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=5) as resp:
            return {"status": resp.status, "body": resp.read().decode()}
    except urllib.error.HTTPError as e:
        return {"status": e.code, "body": e.read().decode()}


OPS = {name[3:]: f for name, f in globals().items() if name.startswith("op_")}


def main():
    # no zenoh.init_log_*: its lines would go to stdout, which carries the answers
    for line in sys.stdin:
        if not line.strip():
            continue
        try:
            r = json.loads(line)
            out = OPS[r["op"]](r)
            out["ok"] = True
        except Exception as e:  # every failure is an answer, never a dead probe
            out = {"ok": False, "error": f"{type(e).__name__}: {e}"}
        print(json.dumps(out), flush=True)


if __name__ == "__main__":
    main()
