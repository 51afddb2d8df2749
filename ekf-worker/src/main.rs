//! `ekf-worker`: run an estimator on Zenoh (`run`), select among running estimators
//! (`select`), or run one offline on a replay file (`replay`).
use clap::{Parser, Subcommand};

mod cli;

#[derive(Parser)]
#[command(name = "ekf-worker", version, about = "uavnav navigation estimators")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Run an estimator offline on a replay CSV file and write the solution.
    Replay(cli::replay::Args),
    /// Run an estimator as a pipeline worker on Zenoh.
    #[cfg(feature = "zenoh")]
    Run(cli::run::Args),
    /// Select among the running workers and publish `nav/selected`.
    #[cfg(feature = "zenoh")]
    Select(cli::select::Args),
}

fn main() -> anyhow::Result<()> {
    #[cfg(feature = "zenoh")]
    common::bus::init_process();
    match Cli::parse().cmd {
        Cmd::Replay(a) => cli::replay::main(a),
        #[cfg(feature = "zenoh")]
        Cmd::Run(a) => cli::run::main(a),
        #[cfg(feature = "zenoh")]
        Cmd::Select(a) => cli::select::main(a),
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
