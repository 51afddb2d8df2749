//! `sensor-publisher transform`: degrade a replay CSV v1 file the way real loggers and
//! receivers do (see [`sensor_publisher::transform`]).
use anyhow::Context;
use common::replay::{self, ReplayWriter};
use sensor_publisher::transform::{self, BlankZeroNsv, Transform};
use std::io::{BufRead, BufReader, BufWriter, Write};

/// Command-line arguments.
#[derive(clap::Args, Debug)]
#[command(
    after_help = "Example: sensor-publisher transform --in car.csv --out car-degraded.csv \
--strip acc,vd,nsv --drop mag,baro --imu-hz 50 --gyro-bias-dps 3 --gnss-delay-s 0.2 --gnss-hz 1\n\n\
The truth rows are kept as they are; a `# transform:` meta line records what was done."
)]
pub struct Args {
    /// Input replay CSV v1 (or PX4 EKF2 replay) file, `-` for standard input.
    #[arg(long = "in")]
    pub input: String,
    /// Output replay CSV v1 file, `-` for standard output.
    #[arg(long)]
    pub out: String,
    /// Field groups to empty: acc (hacc_m, vacc_m, sacc_mps), vd, vel (vn, ve, vd), nsv,
    /// baro_t (comma-separated).
    #[arg(long, value_delimiter = ',')]
    pub strip: Vec<String>,
    /// Sensors to drop: mag, baro (also baro_alt), gnss (comma-separated).
    #[arg(long, value_delimiter = ',')]
    pub drop: Vec<String>,
    /// Decimate the IMU to at most this rate, Hz (rate rows are averaged over each
    /// output interval, increments summed).
    #[arg(long, conflicts_with = "imu_sampled_hz")]
    pub imu_hz: Option<f64>,
    /// Decimate the IMU to at most this rate by point sampling, Hz: each output row is
    /// the last rate row of its interval as it is (an autopilot's telemetry stream).
    #[arg(long)]
    pub imu_sampled_hz: Option<f64>,
    /// Add a constant gyro bias, °/s: X (all axes) or X,Y,Z (body FRD).
    #[arg(long, allow_hyphen_values = true)]
    pub gyro_bias_dps: Option<String>,
    /// Add a constant accelerometer bias, m/s²: X (all axes) or X,Y,Z (body FRD).
    #[arg(long, allow_hyphen_values = true)]
    pub accel_bias_mps2: Option<String>,
    /// Time-stamp GNSS fixes this much later (arrival instead of validity), s.
    #[arg(long)]
    pub gnss_delay_s: Option<f64>,
    /// Decimate GNSS to at most this rate, Hz.
    #[arg(long)]
    pub gnss_hz: Option<f64>,
}

/// The transform the arguments ask for.
pub fn transform_of(a: &Args) -> anyhow::Result<Transform> {
    let t = Transform {
        strip: transform::parse_strip(&a.strip.join(","))?,
        drop: transform::parse_drop(&a.drop.join(","))?,
        imu_hz: a.imu_hz.or(a.imu_sampled_hz),
        imu_point: a.imu_sampled_hz.is_some(),
        gyro_bias_dps: a
            .gyro_bias_dps
            .as_deref()
            .map(|s| transform::parse_vec3("--gyro-bias-dps", s))
            .transpose()?,
        accel_bias_mps2: a
            .accel_bias_mps2
            .as_deref()
            .map(|s| transform::parse_vec3("--accel-bias-mps2", s))
            .transpose()?,
        gnss_delay_s: a.gnss_delay_s,
        gnss_hz: a.gnss_hz,
    };
    t.validate()?;
    Ok(t)
}

/// Run the command.
pub fn main(a: Args) -> anyhow::Result<()> {
    let t = transform_of(&a)?;
    let input: Box<dyn BufRead> = if a.input == "-" {
        Box::new(BufReader::new(std::io::stdin().lock()))
    } else {
        let f = std::fs::File::open(&a.input).with_context(|| format!("opening {}", a.input))?;
        Box::new(BufReader::with_capacity(1 << 20, f))
    };
    let (records, mut meta, warnings) =
        replay::read_all(input).with_context(|| format!("reading {}", a.input))?;
    let (out_records, st) = t.apply(&records)?;
    meta.other.push((
        "transform".into(),
        format!("{} (sensor-publisher transform)", t.describe()),
    ));
    let out: Box<dyn Write> = if a.out == "-" {
        Box::new(BufWriter::new(std::io::stdout().lock()))
    } else {
        let f = std::fs::File::create(&a.out).with_context(|| format!("creating {}", a.out))?;
        Box::new(BufWriter::with_capacity(1 << 20, f))
    };
    let mut w = ReplayWriter::with_meta(BlankZeroNsv::new(out), &meta)?;
    for r in &out_records {
        w.write(r).with_context(|| format!("writing {}", a.out))?;
    }
    w.finish()?
        .into_inner()
        .with_context(|| format!("writing {}", a.out))?;
    let mut err = std::io::stderr().lock();
    for wn in &warnings {
        writeln!(
            err,
            "{}: line {}: {} ({}×)",
            a.input, wn.line, wn.message, wn.count
        )?;
    }
    writeln!(
        err,
        "{}: {}: {} → {} records (imu {} → {}, gnss {} → {}, {} dropped)",
        a.out,
        t.describe(),
        st.records_in,
        st.records_out,
        st.imu_in,
        st.imu_out,
        st.gnss_in,
        st.gnss_out,
        st.dropped
    )?;
    Ok(())
}
