//! Sensor models, determinism, faults, raw words and replay output of the simulator.
use common::msg::FixType;
use common::replay::{ReplayReader, ReplayRecord};
use sensor_publisher::sim::{self, raw, Fault, Rates, RawDevice, SensorKind, SimEvent, Simulation};

/// Overlapping Allan deviation at cluster sizes `m` (samples), from cumulative sums.
fn oadev(y: &[f64], dt: f64, ms: &[usize]) -> Vec<(f64, f64)> {
    let mut c = vec![0.0; y.len() + 1];
    for (i, v) in y.iter().enumerate() {
        c[i + 1] = c[i] + v;
    }
    ms.iter()
        .filter(|&&m| 2 * m < y.len())
        .map(|&m| {
            let n = y.len() + 1 - 2 * m;
            let mut s = 0.0;
            for k in 0..n {
                let a = (c[k + m] - c[k]) / m as f64;
                let b = (c[k + 2 * m] - c[k + m]) / m as f64;
                s += (b - a) * (b - a);
            }
            (m as f64 * dt, (s / (2.0 * n as f64)).sqrt())
        })
        .collect()
}

#[test]
fn allan_deviation_of_a_long_static_run_recovers_configured_noise() {
    let hz = 50.0;
    let hours = 8.0;
    let rates = Rates {
        imu_hz: hz,
        mag_hz: 0.0,
        baro_hz: 0.0,
        gnss_hz: 0.0,
        truth_hz: 0.0,
    };
    let cfg = sim::scenario("static", 11)
        .unwrap()
        .with_rates(rates)
        .with_duration(hours * 3600.0);
    let gcfg = cfg.sensors.gyro.clone();
    let acfg = cfg.sensors.accel.clone();
    let mut gx = Vec::new();
    let mut az = Vec::new();
    for ev in Simulation::new(cfg).unwrap() {
        if let SimEvent::Imu(s) = ev {
            let (w, a) = s.rate_and_force();
            gx.push(w[0].to_degrees());
            az.push(a[2] / sim::earth::G0 * 1e6); // µg
        }
    }
    let ms: Vec<usize> = (0..22).map(|k| 1usize << k).collect();
    let dt = 1.0 / hz;
    for (name, y, n_cfg, b_cfg) in [
        (
            "gyro x °/s",
            &gx,
            gcfg.arw_dps_rthz,
            gcfg.bias_instability_dph / 3600.0,
        ),
        (
            "accel z µg",
            &az,
            acfg.noise_ug_rthz,
            acfg.bias_instability_ug,
        ),
    ] {
        let ad = oadev(y, dt, &ms);
        // White noise: σ(τ) √τ at τ ≈ 1 s (slope −½ region).
        let (tau1, s1) = ad.iter().copied().find(|(t, _)| *t >= 1.0).unwrap();
        let n_est = s1 * tau1.sqrt();
        // Bias instability: floor over τ up to 1/10 of the record.
        let t_max = y.len() as f64 * dt / 10.0;
        let smin = ad
            .iter()
            .filter(|(t, _)| *t <= t_max)
            .map(|(_, s)| *s)
            .fold(f64::INFINITY, f64::min);
        let b_est = smin / 0.664;
        println!("{name}: N {n_est:.5} (cfg {n_cfg}), B {b_est:.6} (cfg {b_cfg:.6})");
        assert!(
            (n_est / n_cfg - 1.0).abs() < 0.10,
            "{name}: N {n_est} vs {n_cfg}"
        );
        assert!(
            (b_est / b_cfg - 1.0).abs() < 0.10,
            "{name}: B {b_est} vs {b_cfg}"
        );
    }
}

fn run(cfg: sim::ScenarioConfig) -> Vec<SimEvent> {
    Simulation::new(cfg).unwrap().collect()
}

#[test]
fn a_seed_reproduces_a_run_bit_for_bit() {
    let cfg = sim::scenario("circuit", 42)
        .unwrap()
        .with_duration(30.0)
        .with_raw_words(true);
    let a = run(cfg.clone());
    let b = run(cfg.clone());
    assert_eq!(a, b);
    let c = run(cfg.with_seed(43));
    assert_eq!(a.len(), c.len());
    assert_ne!(a, c);
}

#[test]
fn gnss_is_delivered_after_its_latency_and_the_stream_is_ordered() {
    let cfg = sim::scenario("circuit", 1).unwrap().with_duration(20.0);
    let evs = run(cfg);
    let mut prev = 0;
    let mut n = 0;
    for e in &evs {
        assert!(e.t_us() >= prev);
        prev = e.t_us();
        if let SimEvent::Gnss { fix, arrival_us } = e {
            assert_eq!(*arrival_us, fix.t_us + 100_000);
            assert_eq!(fix.t_us % 200_000, 0);
            n += 1;
        }
    }
    assert!(n >= 98, "{n}");
}

#[test]
fn faults_appear_where_they_are_injected() {
    let cfg = sim::scenario("circuit", 3)
        .unwrap()
        .with_duration(60.0)
        .with_fault(Fault::GnssOutage {
            start_s: 10.0,
            duration_s: 5.0,
        })
        .with_fault(Fault::GnssJump {
            start_s: 20.0,
            duration_s: 5.0,
            offset_ned_m: [300.0, 0.0, 0.0],
        })
        .with_fault(Fault::GnssFrozen {
            start_s: 30.0,
            duration_s: 5.0,
        })
        .with_fault(Fault::Dropout {
            sensor: SensorKind::Mag,
            start_s: 40.0,
            duration_s: 2.0,
        })
        .with_fault(Fault::VibrationBurst {
            start_s: 50.0,
            duration_s: 5.0,
            gain: 4.0,
        });
    let s = Simulation::new(cfg).unwrap();
    let mut tr = s.trajectory();
    let mut frozen: Option<(f64, f64)> = None;
    let mut mag_in_drop = 0;
    let mut acc_rms = [0.0f64; 2];
    let mut acc_n = [0.0f64; 2];
    for e in s {
        match e {
            SimEvent::Gnss { fix, .. } => {
                let t = fix.t_us as f64 * 1e-6;
                let k = tr.at(t);
                let dn = (fix.lat_deg - k.lat_rad.to_degrees()).to_radians() * 6.37e6;
                if (10.0..15.0).contains(&t) {
                    assert_eq!(fix.fix, FixType::NoFix);
                    assert!(fix.vel_n_mps.is_none());
                } else if (20.0..25.0).contains(&t) {
                    assert!(fix.fix.is_3d() && (dn - 300.0).abs() < 20.0, "jump {dn}");
                } else if (30.0..35.0).contains(&t) {
                    let p = (fix.lat_deg, fix.lon_deg);
                    if let Some(f) = frozen {
                        assert_eq!(f, p);
                    }
                    frozen = Some(p);
                } else {
                    assert!(fix.fix.is_3d() && dn.abs() < 15.0, "t {t} dn {dn}");
                }
            }
            SimEvent::Mag(m) if (40.0..42.0).contains(&(m.t_us as f64 * 1e-6)) => mag_in_drop += 1,
            SimEvent::Imu(i) => {
                let t = i.t_us as f64 * 1e-6;
                let (_, a) = i.rate_and_force();
                let idx = if (50.0..55.0).contains(&t) {
                    1
                } else if (44.0..49.0).contains(&t) {
                    0
                } else {
                    continue;
                };
                acc_rms[idx] += (a[2] + 9.8).powi(2);
                acc_n[idx] += 1.0;
            }
            _ => {}
        }
    }
    assert!(frozen.is_some());
    assert_eq!(mag_in_drop, 0);
    let r = [
        (acc_rms[0] / acc_n[0]).sqrt(),
        (acc_rms[1] / acc_n[1]).sqrt(),
    ];
    assert!(r[1] > 2.5 * r[0], "vibration burst {r:?}");
}

#[test]
fn raw_device_words_decode_to_the_engineering_values() {
    let cfg = sim::scenario("circuit", 9)
        .unwrap()
        .with_duration(40.0)
        .with_raw_words(true)
        .with_rates(Rates {
            imu_hz: 200.0,
            mag_hz: 100.0,
            baro_hz: 50.0,
            gnss_hz: 5.0,
            truth_hz: 0.0,
        });
    let fs = cfg.sensors.baro.full_scale_pa;
    let lsb = cfg.sensors.gyro.lsb_per_dps;
    let cpg = cfg.sensors.accel.counts_per_g();
    let mut last_gyro = [0.0; 3];
    let mut last_accel = [0.0; 3];
    let mut last_mag = [0.0; 3];
    let mut last_baro = 0.0;
    let mut last_fix = None;
    let mut counts = [0usize; 4];
    for e in Simulation::new(cfg).unwrap() {
        match e {
            SimEvent::Imu(s) => (last_gyro, last_accel) = s.rate_and_force(),
            SimEvent::Mag(m) => last_mag = m.field_ut,
            SimEvent::Baro(b) => last_baro = b.pressure_pa,
            SimEvent::Gnss { fix, .. } => last_fix = Some(fix),
            SimEvent::Raw(r) => match r.device {
                RawDevice::Adxrs453(i) => {
                    let w = u32::from_be_bytes(r.bytes[..4].try_into().unwrap());
                    let d = raw::adxrs453_decode(w).expect("parity");
                    assert_eq!(d.status, 1);
                    assert_eq!(d.faults, 0);
                    let rate = (d.rate_counts as f64 / lsb).to_radians();
                    assert!((rate - last_gyro[i as usize]).abs() < 1e-12);
                    counts[0] += 1;
                }
                RawDevice::Fxos8700 => {
                    let b: [u8; 13] = r.bytes[..].try_into().unwrap();
                    let (st, a, m) = raw::fxos8700_decode(&b);
                    assert_eq!(st, 0x0F);
                    for i in 0..3 {
                        assert!((a[i] as f64 / cpg * sim::earth::G0 - last_accel[i]).abs() < 1e-12);
                        assert!((m[i] as f64 * 0.1 - last_mag[i]).abs() < 1e-9);
                    }
                    counts[1] += 1;
                }
                RawDevice::Hsc => {
                    let b: [u8; 4] = r.bytes[..].try_into().unwrap();
                    let (st, p, _t) = raw::hsc_decode(&b);
                    assert_eq!(st, 0);
                    assert!((raw::hsc_counts_to_pa(p, fs) - last_baro).abs() < 1e-9);
                    counts[2] += 1;
                }
                RawDevice::Ubx => {
                    let f = last_fix.unwrap();
                    let b = &r.bytes;
                    assert_eq!(&b[..4], &[0xB5, 0x62, 0x01, 0x07]);
                    let lat =
                        i32::from_le_bytes(b[6 + 28..6 + 32].try_into().unwrap()) as f64 * 1e-7;
                    assert!((lat - f.lat_deg).abs() < 1e-7);
                    let (mut ca, mut cb) = (0u8, 0u8);
                    for x in &b[2..b.len() - 2] {
                        ca = ca.wrapping_add(*x);
                        cb = cb.wrapping_add(ca);
                    }
                    assert_eq!((ca, cb), (b[b.len() - 2], b[b.len() - 1]));
                    counts[3] += 1;
                }
                RawDevice::Nmea => assert!(r.bytes.starts_with(b"$GNGGA")),
            },
            _ => {}
        }
    }
    assert_eq!(counts[0], 3 * 8001);
    assert_eq!(counts[1], 8001);
    assert!(counts[2] > 1900 && counts[3] > 190, "{counts:?}");
}

#[test]
fn write_replay_produces_a_valid_sorted_file_with_truth() {
    let cfg = sim::scenario("multirotor", 4).unwrap().with_duration(30.0);
    let mut buf = Vec::new();
    let stats = sim::write_replay(Simulation::new(cfg).unwrap(), &mut buf).unwrap();
    let mut rd = ReplayReader::new(&buf[..]).unwrap();
    let mut n = 0u64;
    let mut gnss = 0u64;
    let mut truth = 0u64;
    for r in rd.by_ref() {
        match r.unwrap() {
            ReplayRecord::Gnss(_) => gnss += 1,
            ReplayRecord::Truth(_) => truth += 1,
            _ => {}
        }
        n += 1;
    }
    assert!(rd.warnings().is_empty());
    assert_eq!(n, stats.records);
    assert_eq!((gnss, truth), (stats.gnss, stats.truth));
    assert!(gnss >= 149 && truth >= 1500, "{gnss} {truth}");
    assert_eq!(
        rd.meta().truth_description().as_deref(),
        Some("simulator ground truth")
    );
    assert!(rd.meta().origin.is_some());
}

#[test]
fn hil_stream_frames_every_tick_with_valid_checksums() {
    let cfg = sim::scenario("static", 2).unwrap().with_duration(2.0);
    let mut buf = Vec::new();
    let st = sim::write_hil(cfg, &mut buf).unwrap();
    assert_eq!(st.imu, 401);
    assert_eq!(st.bytes as usize, buf.len());
    let mut i = 0;
    let mut kinds = [0usize; 6];
    while i < buf.len() {
        assert_eq!(&buf[i..i + 2], &[0xA5, 0x5A]);
        let (kind, len) = (buf[i + 2], buf[i + 3] as usize);
        let (mut a, mut b) = (0u8, 0u8);
        for x in &buf[i + 2..i + 4 + len] {
            a = a.wrapping_add(*x);
            b = b.wrapping_add(a);
        }
        assert_eq!((a, b), (buf[i + 4 + len], buf[i + 5 + len]));
        if kind == raw::hil::IMU {
            assert_eq!(len, 33);
            let w = u32::from_le_bytes(buf[i + 12..i + 16].try_into().unwrap());
            assert!(raw::adxrs453_decode(w).is_some());
        }
        kinds[kind as usize] += 1;
        i += 6 + len;
    }
    assert_eq!(kinds[raw::hil::IMU as usize], 401);
    assert_eq!(kinds[raw::hil::END as usize], 1);
    assert!(kinds[raw::hil::GNSS as usize] > 20);
}

#[test]
fn clipping_is_flagged_when_the_accelerometer_saturates() {
    let mut cfg = sim::scenario("circuit", 2).unwrap().with_duration(60.0);
    cfg.sensors.accel.range_g = 2.0;
    cfg = cfg.with_fault(Fault::VibrationBurst {
        start_s: 40.0,
        duration_s: 5.0,
        gain: 3.0,
    });
    let mut clipped = 0;
    for e in Simulation::new(cfg).unwrap() {
        if let SimEvent::Imu(s) = e {
            if s.clip.accel() {
                clipped += 1;
                let (_, a) = s.rate_and_force();
                assert!(a.iter().any(|x| x.abs() >= 1.99 * sim::earth::G0));
            }
        }
    }
    assert!(clipped > 10, "{clipped}");
}

#[test]
fn bad_configurations_are_refused_with_the_field_named() {
    let ok = sim::scenario("static", 1).unwrap();
    let e = Simulation::new(ok.clone().with_imu_rate(-5.0))
        .err()
        .unwrap();
    assert!(e.to_string().contains("rates.imu_hz"), "{e}");
    let e = Simulation::new(ok.clone().with_duration(f64::NAN))
        .err()
        .unwrap();
    assert!(e.to_string().contains("duration_s"), "{e}");
    let mut c = ok.clone();
    c.sensors.gnss.pos_gm_tau_s = 0.0;
    let e = Simulation::new(c).err().unwrap();
    assert!(e.to_string().contains("pos_gm_tau_s"), "{e}");
    let mut c = ok;
    c.sensors.accel.scale = [0.0, 1.0, 1.0];
    assert!(Simulation::new(c).is_err());
}

#[test]
fn a_sensor_grade_keeps_the_autopilots_filter() {
    // The fixed-wing's IMU stream is an autopilot's 10 Hz telemetry of 5 Hz-filtered
    // sensors; switching the parts to consumer MEMS (98/218 Hz) must not remove that
    // filter (the 100 Hz motor vibration would then alias to a slow false acceleration).
    use sim::{ScenarioConfig, ScenarioKind, SensorGrade};
    let fw =
        ScenarioConfig::new(ScenarioKind::FixedWing, 1).with_sensor_grade(SensorGrade::Consumer);
    assert_eq!(fw.sensors.gyro.bandwidth_hz, 5.0);
    assert_eq!(fw.sensors.accel.bandwidth_hz, 5.0);
    // Elsewhere the part's own bandwidth (and the car's part keeps its decimation).
    let car = ScenarioConfig::new(ScenarioKind::Car, 1).with_sensor_grade(SensorGrade::Consumer);
    assert_eq!(car.sensors.gyro.bandwidth_hz, 98.0);
    assert_eq!(car.sensors.accel.bandwidth_hz, 218.0);
    assert!(car.sensors.imu_output_average);
}

/// The mean accelerometer error (reading minus the true specific force, body FRD) while
/// the car cruises at 29.9–30.1 m/s minus its mean while it stands, m/s², and the samples
/// of each: what the engine's vibration adds at cruise.
fn car_cruise_minus_rest_accel_error(cfg: sim::ScenarioConfig) -> ([f64; 3], usize, usize) {
    let mut sf = None;
    let mut phase = 0; // 1 rest, 2 cruise
    let mut acc = [[0.0f64; 3]; 2];
    let mut n = [0usize; 2];
    for e in Simulation::new(cfg).unwrap() {
        match e {
            SimEvent::Truth(t) => {
                let v = t.vel_ned_mps[0].hypot(t.vel_ned_mps[1]);
                let a = t.accel_ned_mps2[0].hypot(t.accel_ned_mps2[1]);
                phase = if v < 0.01 {
                    1
                } else if (29.9..30.1).contains(&v) && a < 0.05 {
                    2
                } else {
                    0
                };
                sf = Some(t.specific_force_body_mps2);
            }
            SimEvent::Imu(s) if phase > 0 => {
                let Some(f) = sf else { continue };
                let r = s.rate_and_force().1;
                for i in 0..3 {
                    acc[phase - 1][i] += r[i] - f[i];
                }
                n[phase - 1] += 1;
            }
            _ => {}
        }
    }
    let d = [0, 1, 2].map(|i| acc[1][i] / n[1].max(1) as f64 - acc[0][i] / n[0].max(1) as f64);
    (d, n[0], n[1])
}

#[test]
fn the_car_imu_does_not_alias_the_engine_to_a_constant() {
    use sim::{ScenarioConfig, ScenarioKind};
    let cfg = ScenarioConfig::new(ScenarioKind::Car, 7).with_duration(120.0);
    let mut unfiltered = cfg.clone();
    unfiltered.sensors.imu_output_average = false;
    let (bad, _, _) = car_cruise_minus_rest_accel_error(unfiltered);
    let (good, rest, cruise) = car_cruise_minus_rest_accel_error(cfg);
    eprintln!("car: accelerometer error at 30 m/s minus at rest {bad:.3?} m/s² point-sampled, {good:.3?} decimated ({rest} samples at rest, {cruise} at cruise)");
    assert!(
        rest > 500 && cruise > 500,
        "{rest} samples at rest, {cruise} at cruise"
    );
    assert!(bad[2].abs() > 0.2, "the unfiltered part aliases: {bad:?}");
    assert!(
        good.iter().all(|x| x.abs() < 0.05),
        "at cruise {good:?} m/s²"
    );
}
