//! `sensor-publisher simulate`: write a simulated scenario to a replay CSV v1 file (and,
//! optionally, its raw device words as the firmware's hardware-in-the-loop stream).
use anyhow::{bail, Context};
use sensor_publisher::sim::{self, Fault, SensorKind, Simulation};
use std::io::{BufWriter, Write};

/// Command-line arguments.
#[derive(clap::Args, Debug)]
#[command(
    after_help = "Scenarios: circuit, uav-survey, multirotor, car, fixed-wing, static, \
accel-calibration, gyro-calibration, mag-calibration.\n\nExample: sensor-publisher simulate --scenario circuit --seed 7 --out circuit.csv\n\
A car without magnetometer and barometer, with a consumer-grade IMU: sensor-publisher simulate \
--scenario car --sensors consumer --mag-rate 0 --baro-rate 0 --out car.csv"
)]
pub struct Args {
    /// Scenario name.
    #[arg(long)]
    pub scenario: String,
    /// Seed (runs with one seed are identical bit for bit).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output replay CSV v1 file (`-` for standard output).
    #[arg(long)]
    pub out: String,
    /// Duration, s (flight scenarios: shorter than one flight truncates, longer adds
    /// circuits/legs and ends after landing).
    #[arg(long)]
    pub duration: Option<f64>,
    /// IMU rate, Hz.
    #[arg(long)]
    pub imu_rate: Option<f64>,
    /// Magnetometer rate, Hz (0 = off).
    #[arg(long)]
    pub mag_rate: Option<f64>,
    /// Barometer rate, Hz (0 = off).
    #[arg(long)]
    pub baro_rate: Option<f64>,
    /// GNSS rate, Hz (0 = off).
    #[arg(long)]
    pub gnss_rate: Option<f64>,
    /// Truth rate, Hz (0 = no truth rows).
    #[arg(long)]
    pub truth_rate: Option<f64>,
    /// GNSS outage START_S:DURATION_S (repeatable).
    #[arg(long, value_name = "START_S:DURATION_S")]
    pub gnss_outage: Vec<String>,
    /// GNSS position jump START_S:DURATION_S:NORTH_M[:EAST_M[:DOWN_M]] (repeatable).
    #[arg(long, value_name = "START:DUR:N[:E[:D]]")]
    pub gnss_jump: Vec<String>,
    /// Frozen GNSS fix START_S:DURATION_S (repeatable).
    #[arg(long, value_name = "START_S:DURATION_S")]
    pub gnss_frozen: Vec<String>,
    /// Sensor dropout SENSOR:START_S:DURATION_S, SENSOR one of imu, mag, baro, gnss.
    #[arg(long, value_name = "SENSOR:START:DUR")]
    pub dropout: Vec<String>,
    /// Vibration burst START_S:DURATION_S:GAIN (repeatable).
    #[arg(long, value_name = "START:DUR:GAIN")]
    pub vibration_burst: Vec<String>,
    /// Sensor grade: `thesis` (the thesis unit, default) or `consumer` (uncalibrated
    /// consumer-grade MEMS: gyro biases up to 4 °/s, accelerometer biases up to
    /// 0.5 m/s², more noise).
    #[arg(long, default_value = "thesis")]
    pub sensors: String,
    /// Accelerometer range, g (2, 4 or 8).
    #[arg(long)]
    pub accel_range: Option<f64>,
    /// Leave out Earth rotation.
    #[arg(long)]
    pub no_earth_rotation: bool,
    /// Also write the raw device words (ADXRS453 SPI words, FXOS8700 bursts, HSC bytes,
    /// UBX/NMEA) as the firmware's HIL record stream to this file.
    #[arg(long)]
    pub raw_out: Option<String>,
}

fn nums(s: &str, what: &str, min: usize, max: usize) -> anyhow::Result<Vec<f64>> {
    let v: Vec<f64> = s
        .split(':')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("{what} `{s}`: not numbers"))?;
    if v.len() < min || v.len() > max {
        bail!("{what} `{s}`: expected {min} to {max} numbers separated by `:`");
    }
    Ok(v)
}

fn faults(a: &Args) -> anyhow::Result<Vec<Fault>> {
    let mut f = Vec::new();
    for s in &a.gnss_outage {
        let v = nums(s, "--gnss-outage", 2, 2)?;
        f.push(Fault::GnssOutage {
            start_s: v[0],
            duration_s: v[1],
        });
    }
    for s in &a.gnss_frozen {
        let v = nums(s, "--gnss-frozen", 2, 2)?;
        f.push(Fault::GnssFrozen {
            start_s: v[0],
            duration_s: v[1],
        });
    }
    for s in &a.gnss_jump {
        let v = nums(s, "--gnss-jump", 3, 5)?;
        f.push(Fault::GnssJump {
            start_s: v[0],
            duration_s: v[1],
            offset_ned_m: [
                v[2],
                v.get(3).copied().unwrap_or(0.0),
                v.get(4).copied().unwrap_or(0.0),
            ],
        });
    }
    for s in &a.vibration_burst {
        let v = nums(s, "--vibration-burst", 3, 3)?;
        f.push(Fault::VibrationBurst {
            start_s: v[0],
            duration_s: v[1],
            gain: v[2],
        });
    }
    for s in &a.dropout {
        let (name, rest) = s
            .split_once(':')
            .with_context(|| format!("--dropout `{s}`: expected SENSOR:START:DUR"))?;
        let sensor = match name.trim() {
            "imu" => SensorKind::Imu,
            "mag" => SensorKind::Mag,
            "baro" => SensorKind::Baro,
            "gnss" => SensorKind::Gnss,
            o => bail!("--dropout `{s}`: unknown sensor `{o}` (imu, mag, baro, gnss)"),
        };
        let v = nums(rest, "--dropout", 2, 2)?;
        f.push(Fault::Dropout {
            sensor,
            start_s: v[0],
            duration_s: v[1],
        });
    }
    Ok(f)
}

/// Build the configuration from the arguments.
pub fn config(a: &Args) -> anyhow::Result<sim::ScenarioConfig> {
    let mut cfg = sim::scenario(&a.scenario, a.seed)?;
    let grade = sim::SensorGrade::from_name(&a.sensors)
        .with_context(|| format!("--sensors `{}`: expected thesis or consumer", a.sensors))?;
    cfg = cfg.with_sensor_grade(grade);
    if let Some(d) = a.duration {
        cfg = cfg.with_duration(d);
    }
    if let Some(r) = a.imu_rate {
        cfg.rates.imu_hz = r;
    }
    if let Some(r) = a.mag_rate {
        cfg.rates.mag_hz = r;
    }
    if let Some(r) = a.baro_rate {
        cfg.rates.baro_hz = r;
    }
    if let Some(r) = a.gnss_rate {
        cfg.rates.gnss_hz = r;
    }
    if let Some(r) = a.truth_rate {
        cfg.rates.truth_hz = r;
    }
    if let Some(g) = a.accel_range {
        if ![2.0, 4.0, 8.0].contains(&g) {
            bail!("--accel-range must be 2, 4 or 8 g");
        }
        cfg.sensors.accel.range_g = g;
    }
    cfg.earth_rotation = !a.no_earth_rotation;
    cfg.faults = faults(a)?;
    Ok(cfg)
}

/// Run the command.
pub fn main(a: Args) -> anyhow::Result<()> {
    let cfg = config(&a)?;
    let sim = Simulation::new(cfg.clone())?;
    let dur = sim.duration_s();
    let t0 = std::time::Instant::now();
    let stats = if a.out == "-" {
        let out = std::io::stdout().lock();
        sim::write_replay(sim, BufWriter::new(out))?
    } else {
        let f = std::fs::File::create(&a.out).with_context(|| format!("creating {}", a.out))?;
        sim::write_replay(sim, BufWriter::with_capacity(1 << 20, f))
            .with_context(|| format!("writing {}", a.out))?
    };
    let el = t0.elapsed().as_secs_f64();
    let mut err = std::io::stderr().lock();
    writeln!(
        err,
        "{}: scenario {} seed {}, {:.1} s simulated in {:.2} s ({:.0}× real time): {} records ({} imu, {} gnss, {} truth)",
        a.out,
        a.scenario,
        a.seed,
        dur,
        el,
        dur / el.max(1e-9),
        stats.records,
        stats.imu,
        stats.gnss,
        stats.truth
    )?;
    if let Some(p) = &a.raw_out {
        let f = std::fs::File::create(p).with_context(|| format!("creating {p}"))?;
        let h = sim::write_hil(cfg, BufWriter::with_capacity(1 << 20, f))
            .with_context(|| format!("writing {p}"))?;
        writeln!(
            err,
            "{p}: {} IMU ticks, {} baro, {} GNSS chunks, {} bytes",
            h.imu, h.baro, h.gnss, h.bytes
        )?;
    }
    Ok(())
}
