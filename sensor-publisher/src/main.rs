//! `sensor-publisher`: publish raw sensor streams on Zenoh (default command), or write a
//! simulated scenario to a replay file (`simulate`), calibrate sensors (`calibrate`), or
//! convert a MAVLink telemetry log (`mavlink-to-replay`).
use clap::{Parser, Subcommand};

mod cli;

#[derive(Parser)]
#[command(
    name = "sensor-publisher",
    version,
    about = "uavnav raw sensor sources",
    args_conflicts_with_subcommands = true,
    subcommand_negates_reqs = true
)]
struct Cli {
    #[command(subcommand)]
    cmd: Option<Cmd>,
    #[cfg(feature = "zenoh")]
    #[command(flatten)]
    publish: cli::publish::Args,
}

#[derive(Subcommand)]
enum Cmd {
    /// Write a simulated scenario to a replay CSV file.
    Simulate(cli::simulate::Args),
    /// Degrade a replay CSV file (strip fields, drop sensors, decimate, bias, delay).
    Transform(cli::transform::Args),
    /// Calibrate sensors and characterise their noise (Allan variance).
    #[command(subcommand)]
    Calibrate(cli::calibrate::Cmd),
    /// Convert a MAVLink telemetry log (.tlog) to a replay CSV file.
    MavlinkToReplay(cli::mavlink_to_replay::Args),
}

fn main() -> anyhow::Result<()> {
    #[cfg(feature = "zenoh")]
    common::bus::init_process();
    let c = Cli::parse();
    match c.cmd {
        Some(Cmd::Simulate(a)) => cli::simulate::main(a),
        Some(Cmd::Calibrate(c)) => cli::calibrate::main(c),
        Some(Cmd::Transform(a)) => cli::transform::main(a),
        Some(Cmd::MavlinkToReplay(a)) => cli::mavlink_to_replay::main(a),
        #[cfg(feature = "zenoh")]
        None => cli::publish::main(c.publish),
        #[cfg(not(feature = "zenoh"))]
        None => anyhow::bail!("built without the `zenoh` feature: only `simulate`, `transform` and `calibrate` are available"),
    }
}

#[cfg(test)]
mod cli_tests {
    /// clap's own consistency checks (unique argument names, valid defaults) over every
    /// subcommand, which otherwise panic only when that subcommand is parsed.
    #[test]
    fn command_line_is_consistent() {
        use clap::CommandFactory;
        super::Cli::command().debug_assert();
    }
}
