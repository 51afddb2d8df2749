//! The deployment's Zenoh configurations parse with Zenoh's own schema and say what the
//! deployment guide promises: logins on every link, mutual TLS and a verified name on the
//! radio, loopback-only TCP, one rate budget per radio key, access control default deny.
//! The behaviour of the same files with real routers is in `two_hosts.rs`; here the Rust
//! clients' login path (`--zenoh-login`) is checked against a router that asks for logins.

use std::collections::BTreeSet;
use std::path::PathBuf;

use common::bus::{Bus, BusArgs, Mode};
use serde_json::Value;
use zenoh::key_expr::KeyExpr;

fn dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("zenoh")
}

fn load(name: &str) -> zenoh::Config {
    zenoh::Config::from_file(dir().join(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
}

fn json(c: &zenoh::Config, path: &str) -> Value {
    serde_json::from_str(&c.get_json(path).unwrap_or_else(|e| panic!("{path}: {e}"))).unwrap()
}

fn strings(v: &Value) -> Vec<String> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_str().unwrap().to_string())
        .collect()
}

fn by_id<'a>(list: &'a Value, id: &str) -> &'a Value {
    list.as_array()
        .unwrap()
        .iter()
        .find(|x| x["id"] == id)
        .unwrap_or_else(|| panic!("no `{id}` in {list}"))
}

#[test]
fn every_config_parses() {
    let mut n = 0;
    for e in std::fs::read_dir(dir()).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "json5") {
            zenoh::Config::from_file(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            n += 1;
        }
    }
    assert!(n >= 4, "expected the four configurations, found {n}");
}

#[test]
fn aircraft_router_policies() {
    let c = load("aircraft-router.json5");
    assert_eq!(json(&c, "mode"), "router");
    assert_eq!(json(&c, "scouting/multicast/enabled"), false);
    assert_eq!(json(&c, "access_control/enabled"), true);
    assert_eq!(json(&c, "access_control/default_permission"), "deny");
    // The local processes' Unix socket, TCP only on loopback; the radio is QUIC with client
    // certificates; every link logs in.
    let listen = strings(&json(&c, "listen/endpoints"));
    for ep in &listen {
        assert!(
            ep.starts_with("tcp/127.0.0.1:")
                || ep.starts_with("quic/")
                || ep == "unixsock-stream//run/uavnav/zenoh.sock",
            "listener {ep}"
        );
    }
    assert_eq!(
        strings(&json(&load("aircraft-client.json5"), "connect/endpoints")),
        [listen[0].clone()],
        "local processes connect to the router's Unix socket"
    );
    assert_eq!(json(&c, "transport/link/tls/enable_mtls"), true);
    assert!(json(&c, "transport/auth/usrpwd/dictionary_file").is_string());
    assert!(json(&c, "transport/auth/usrpwd/password").is_null());
    // Subjects: local = loopback AND user local; ground = QUIC AND user ground AND CN.
    let subjects = json(&c, "access_control/subjects");
    let local = by_id(&subjects, "local");
    assert_eq!(strings(&local["interfaces"]), ["lo"]);
    assert_eq!(strings(&local["usernames"]), ["local"]);
    // A Unix-socket link has no interface: its own subject, the same login.
    let socket = by_id(&subjects, "local-socket");
    assert_eq!(strings(&socket["link_protocols"]), ["unixsock-stream"]);
    assert_eq!(strings(&socket["usernames"]), ["local"]);
    let policies = json(&c, "access_control/policies");
    assert_eq!(
        strings(&by_id(&policies, "local")["subjects"]),
        ["local", "local-socket"]
    );
    let ground = by_id(&subjects, "ground");
    assert_eq!(strings(&ground["link_protocols"]), ["quic"]);
    assert_eq!(strings(&ground["usernames"]), ["ground"]);
    assert_eq!(strings(&ground["cert_common_names"]), ["uavnav-ground"]);
    // The ground publishes nothing and declares nothing the aircraft would act on.
    let rules = json(&c, "access_control/rules");
    let policy = by_id(&policies, "ground");
    for id in strings(&policy["rules"]) {
        let r = by_id(&rules, &id);
        let msgs = strings(&r["messages"]);
        if strings(&r["flows"]).contains(&"ingress".to_string()) {
            for m in [
                "put",
                "delete",
                "declare_queryable",
                "liveliness_token",
                "reply",
            ] {
                assert!(!msgs.contains(&m.to_string()), "ground may {m}: rule {id}");
            }
            if msgs.contains(&"query".to_string()) {
                for k in strings(&r["key_exprs"]) {
                    assert!(
                        k.contains("/cmd/") || k.ends_with("/nav/*"),
                        "ground queries {k}"
                    );
                }
            }
        }
        assert_eq!(r["permission"], "allow");
    }
}

/// The rules of the downsampling item `id`: (key, freq).
fn ds_rules(c: &zenoh::Config, id: &str) -> (Value, Vec<(String, f64)>) {
    let ds = json(c, "downsampling");
    let item = by_id(&ds, id).clone();
    let rules = item["rules"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            (
                r["key_expr"].as_str().unwrap().to_string(),
                r["freq"].as_f64().unwrap(),
            )
        })
        .collect();
    (item, rules)
}

#[test]
fn radio_lists_agree() {
    // Zenoh keeps one budget per downsampling rule, shared by every key the rule matches,
    // and picks an arbitrary rule when two match: the rules must be disjoint, and the
    // ground may receive exactly the keys that have a budget.
    let c = load("aircraft-router.json5");
    let (item, rules) = ds_rules(&c, "radio-data");
    assert_eq!(strings(&item["link_protocols"]), ["quic"]);
    assert_eq!(strings(&item["flows"]), ["egress"]);
    assert_eq!(strings(&item["messages"]), ["put", "delete"]);
    for (i, (a, fa)) in rules.iter().enumerate() {
        assert!(*fa > 0.0, "{a}: freq {fa}");
        for (b, _) in &rules[i + 1..] {
            let (ka, kb) = (
                KeyExpr::new(a.as_str()).unwrap(),
                KeyExpr::new(b.as_str()).unwrap(),
            );
            assert!(!ka.intersects(&kb), "rules {a} and {b} share a budget");
        }
    }
    let budgeted: BTreeSet<String> = rules.iter().map(|r| r.0.clone()).collect();
    let rcv = by_id(&json(&c, "access_control/rules"), "ground-receives").clone();
    assert_eq!(strings(&rcv["messages"]), ["put", "delete"]);
    let allowed: BTreeSet<String> = strings(&rcv["key_exprs"]).into_iter().collect();
    assert_eq!(budgeted, allowed, "downsampling and ground-receives differ");
    // `nav/selected` has its own budget and every key class the aircraft publishes is
    // covered (for the default node names of the shipped units and launch files).
    let k = common::keys::Keys::new("ul-01").unwrap();
    let mut keys = vec![k.nav_selected(), k.sim_truth()];
    for t in common::keys::RawTopic::ALL {
        keys.push(k.raw(t));
    }
    for id in ["thesis", "eskf", "px4"] {
        keys.push(k.nav(id));
    }
    for n in [
        "sensors",
        "thesis",
        "eskf",
        "px4",
        "selector",
        "can-gateway",
        "rs232-console",
    ] {
        keys.push(k.health(n));
    }
    for n in ["sensors", "can-gateway"] {
        keys.push(k.status(n));
    }
    for key in &keys {
        let ke = KeyExpr::new(key.as_str()).unwrap();
        let n = budgeted
            .iter()
            .filter(|r| KeyExpr::new(r.as_str()).unwrap().intersects(&ke))
            .count();
        assert_eq!(n, 1, "{key} matches {n} budgets");
    }
    // Queries from the ground are rate-limited on the way in (so are their replies).
    let (q, qrules) = ds_rules(&c, "radio-queries");
    assert_eq!(strings(&q["flows"]), ["ingress"]);
    assert_eq!(strings(&q["messages"]), ["query"]);
    let cmds = by_id(&json(&c, "access_control/rules"), "ground-commands").clone();
    let qk: BTreeSet<String> = qrules.into_iter().map(|r| r.0).collect();
    let ck: BTreeSet<String> = strings(&cmds["key_exprs"]).into_iter().collect();
    assert_eq!(qk, ck, "every key the ground may query has a query budget");
}

#[test]
fn ground_router_and_clients() {
    let g = load("ground-router.json5");
    assert_eq!(json(&g, "mode"), "router");
    let connect = strings(&json(&g, "connect/endpoints"));
    assert!(
        connect.iter().all(|e| e.starts_with("quic/")),
        "{connect:?}"
    );
    assert_eq!(
        strings(&json(&g, "listen/endpoints")),
        ["tcp/127.0.0.1:7447"]
    );
    // Present the ground certificate, verify the aircraft's name.
    assert_eq!(json(&g, "transport/link/tls/enable_mtls"), true);
    assert_eq!(json(&g, "transport/link/tls/verify_name_on_connect"), true);
    assert!(json(&g, "transport/link/tls/connect_certificate").is_string());
    // Ground tools log in (a dictionary), the router's own login is not in the file.
    assert!(json(&g, "transport/auth/usrpwd/dictionary_file").is_string());
    assert!(json(&g, "transport/auth/usrpwd/password").is_null());
    // make-certs.sh names the shipped `connect` address in the aircraft certificate.
    let script = std::fs::read_to_string(dir().join("../scripts/make-certs.sh")).unwrap();
    let host = connect[0]
        .trim_start_matches("quic/")
        .rsplit_once(':')
        .unwrap()
        .0;
    assert!(
        script.contains(&format!("set -- {host}")),
        "make-certs.sh default is not {host}"
    );
    for (f, ep) in [
        (
            "aircraft-client.json5",
            "unixsock-stream//run/uavnav/zenoh.sock",
        ),
        ("ground-client.json5", "tcp/127.0.0.1:7447"),
    ] {
        let c = load(f);
        assert_eq!(json(&c, "mode"), "client", "{f}");
        assert_eq!(json(&c, "scouting/multicast/enabled"), false, "{f}");
        assert_eq!(strings(&json(&c, "connect/endpoints")), [ep], "{f}");
        assert!(
            json(&c, "transport/auth/usrpwd/password").is_null(),
            "{f} holds a secret"
        );
    }
}

#[test]
fn rust_clients_log_in_with_zenoh_login() {
    // A router that asks for logins (the aircraft router's auth section) and the shipped
    // client configuration: the process gets in with --zenoh-login, not without or with a
    // wrong password.
    let port = testkit::free_port();
    let tmp = tempfile::tempdir().unwrap();
    let users = tmp.path().join("zenoh-users.txt");
    std::fs::write(&users, "local:s3cret\nground:other\n").unwrap();
    let good = tmp.path().join("local-login");
    std::fs::write(&good, "local:s3cret\n").unwrap();
    let bad = tmp.path().join("bad-login");
    std::fs::write(&bad, "local:guess\n").unwrap();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let mut r = zenoh::Config::default();
        r.insert_json5("mode", "\"router\"").unwrap();
        r.insert_json5("listen/endpoints", &format!("[\"tcp/127.0.0.1:{port}\"]"))
            .unwrap();
        r.insert_json5("scouting/multicast/enabled", "false")
            .unwrap();
        let a = load("aircraft-router.json5");
        r.insert_json5(
            "transport/auth/usrpwd",
            &a.get_json("transport/auth/usrpwd").unwrap(),
        )
        .unwrap();
        r.insert_json5(
            "transport/auth/usrpwd/dictionary_file",
            &serde_json::to_string(&users).unwrap(),
        )
        .unwrap();
        let router = zenoh::open(r).await.unwrap();
        let args = |login: Option<&PathBuf>| BusArgs {
            mode: Mode::Client,
            zenoh_config: Some(dir().join("aircraft-client.json5")),
            connect: vec![format!("tcp/127.0.0.1:{port}")],
            zenoh_login: login.cloned(),
            ..Default::default()
        };
        let bus = Bus::open(&args(Some(&good))).await.expect("login accepted");
        let routers: Vec<_> = bus.session().info().routers_zid().await.collect();
        assert_eq!(routers, vec![router.zid()]);
        assert!(Bus::open(&args(None)).await.is_err(), "no login accepted");
        assert!(
            Bus::open(&args(Some(&bad))).await.is_err(),
            "wrong password accepted"
        );
        // A malformed login file is a clear error before any connection.
        std::fs::write(&bad, "no colon here\n").unwrap();
        let e = args(Some(&bad)).to_config().unwrap_err().to_string();
        assert!(e.contains("user:password"), "{e}");
    });
}

#[test]
fn systemd_units_reference_the_configs() {
    let d = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("systemd");
    let mut n = 0;
    for e in std::fs::read_dir(&d).unwrap() {
        let p = e.unwrap().path();
        let t = std::fs::read_to_string(&p).unwrap();
        if p.extension().is_some_and(|x| x == "service") {
            n += 1;
            assert!(t.contains("ExecStart=/usr/local/bin/"), "{}", p.display());
            assert!(t.contains("Restart=always"), "{}", p.display());
            for cfg in [
                "aircraft-client.json5",
                "aircraft-router.json5",
                "ground-router.json5",
            ] {
                if t.contains(cfg) {
                    assert!(dir().join(cfg).is_file());
                }
            }
            // Every Zenoh client logs in; every router is uavnav-router.
            if t.contains("aircraft-client.json5") {
                assert!(
                    t.contains("UAVNAV_ZENOH_LOGIN=/etc/uavnav/local-login"),
                    "{}",
                    p.display()
                );
            }
            if t.contains("router.json5") {
                assert!(
                    t.contains("ExecStart=/usr/local/bin/uavnav-router "),
                    "{}",
                    p.display()
                );
            }
            // The aircraft router's socket directory, owner and group only.
            if t.contains("aircraft-router.json5") {
                assert!(
                    t.contains("RuntimeDirectory=uavnav\nRuntimeDirectoryMode=0750"),
                    "{}",
                    p.display()
                );
            }
            assert!(!t.contains("zenohd"), "{}", p.display());
        }
    }
    assert!(n >= 7);
}

#[test]
fn launch_files_use_the_router_and_log_in() {
    let d = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("launch");
    for (f, router_cfg, client_cfg) in [
        (
            "aircraft.toml",
            "aircraft-router.json5",
            "aircraft-client.json5",
        ),
        ("ground.toml", "ground-router.json5", "ground-client.json5"),
    ] {
        let l = uavnav_deploy::launch::LaunchFile::load(&d.join(f)).unwrap();
        let first = &l.processes[0];
        assert_eq!(
            first.command, "uavnav-router",
            "{f}: the router starts first"
        );
        assert!(first.args[0].ends_with(router_cfg), "{f}");
        assert!(dir().join(router_cfg).is_file());
        for p in &l.processes[1..] {
            assert!(
                p.args.iter().any(|a| a.ends_with(client_cfg)),
                "{f}: {}",
                p.name
            );
            assert_eq!(
                p.env.get("UAVNAV_ZENOH_LOGIN").map(String::as_str),
                Some("/etc/uavnav/local-login"),
                "{f}: {}",
                p.name
            );
        }
    }
}

#[test]
fn nav_selected_goes_first_on_the_radio() {
    // Zenoh applies the QoS overwrite items in order (the last match wins): on QUIC egress
    // every uavnav key drops to background, heartbeats rise to data_low, and `nav/selected`
    // ends at real_time — what keeps its budget through a lossy radio (two_hosts.rs).
    let c = load("aircraft-router.json5");
    let items = json(&c, "qos/network");
    let items = items.as_array().unwrap();
    let last_for = |key: &str| -> String {
        let ke = KeyExpr::new(key).unwrap();
        let matching: Vec<&Value> = items
            .iter()
            .filter(|i| {
                strings(&i["key_exprs"])
                    .iter()
                    .any(|k| KeyExpr::new(k.as_str()).unwrap().intersects(&ke))
            })
            .collect();
        for i in &matching {
            assert_eq!(strings(&i["link_protocols"]), ["quic"], "{i}");
            assert_eq!(strings(&i["flows"]), ["egress"], "{i}");
        }
        matching
            .last()
            .map(|i| i["overwrite"]["priority"].as_str().unwrap().to_string())
            .unwrap_or_default()
    };
    assert_eq!(last_for("uavnav/ul-01/nav/selected"), "real_time");
    assert_eq!(last_for("uavnav/ul-01/health/eskf"), "data_low");
    for k in [
        "uavnav/ul-01/raw/imu",
        "uavnav/ul-01/raw/imu_batch",
        "uavnav/ul-01/nav/eskf",
        "uavnav/ul-01/sim/truth",
    ] {
        assert_eq!(last_for(k), "background", "{k}");
    }
}
