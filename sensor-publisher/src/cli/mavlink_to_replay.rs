//! `sensor-publisher mavlink-to-replay`: a MAVLink `.tlog` telemetry log as a replay CSV v1
//! file (see [`sensor_publisher::sources::mavlink_tlog`]).
use anyhow::Context;
use sensor_publisher::sources::mavlink_tlog::tlog_to_replay;
use std::io::{BufWriter, Write};

/// Command-line arguments.
#[derive(clap::Args, Debug)]
#[command(after_help = "Example: sensor-publisher mavlink-to-replay flight.tlog --out flight.csv")]
pub struct Args {
    /// The `.tlog` file (8-byte big-endian µs time stamp + raw frame, repeated).
    pub tlog: std::path::PathBuf,
    /// Output replay CSV v1 file (`-` for standard output).
    #[arg(long)]
    pub out: String,
}

pub fn main(a: Args) -> anyhow::Result<()> {
    let input =
        std::fs::File::open(&a.tlog).with_context(|| format!("opening {}", a.tlog.display()))?;
    let name = a.tlog.file_name().map_or_else(
        || a.tlog.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    );
    let out: Box<dyn Write> = if a.out == "-" {
        Box::new(std::io::stdout().lock())
    } else {
        Box::new(std::fs::File::create(&a.out).with_context(|| format!("creating {}", a.out))?)
    };
    let s = tlog_to_replay(std::io::BufReader::new(input), BufWriter::new(out), &name)
        .with_context(|| format!("converting {}", a.tlog.display()))?;
    eprintln!("{}", serde_json::to_string(&s)?);
    Ok(())
}
