//! `ekf-worker select`: the selector process publishing `nav/selected`.

use std::time::Duration;

use anyhow::Context;
use common::bus::{Bus, BusArgs};
use ekf_worker::worker::select::{run_selector, SelectorConfig};

/// Command-line arguments.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Node name (answers on `cmd/<NAME>/status` and `cmd/<NAME>/select`).
    #[arg(long, default_value = "selector")]
    name: String,
    /// Start with this estimator forced (manual override; `select auto` clears it).
    #[arg(long, value_name = "ID")]
    prefer: Option<String>,
    /// A worker whose last solution is older than this is replaced, ms.
    #[arg(long, value_name = "MS", default_value_t = 60)]
    nav_timeout_ms: u64,
    /// A worker whose last heartbeat is older than this is replaced, ms (≤ 100).
    #[arg(long, value_name = "MS", default_value_t = 100)]
    heartbeat_timeout_ms: u64,
    /// Minimum time between switches to a better estimator, ms.
    #[arg(long, value_name = "MS", default_value_t = 1000)]
    min_dwell_ms: u64,
    /// Estimator variants, most trusted first (comma-separated; `none` ranks all equally,
    /// as PX4's selector does). A more trusted variant is preferred while it passes its
    /// gates; a less trusted one replaces the selected estimator on test ratios only
    /// while that one fails its own gates.
    #[arg(long, value_name = "LIST", default_value = "eskf,px4,thesis")]
    variant_order: String,
    /// Longest time between two evaluations when no input arrives, ms. The policy is
    /// also evaluated at every input and at the instant a timeout or a comparison falls
    /// due, so this only bounds how stale the refusal counters of the heartbeat get.
    #[arg(long, value_name = "MS", default_value_t = 50)]
    tick_ms: u64,
    #[command(flatten)]
    bus: BusArgs,
}

pub fn main(a: Args) -> anyhow::Result<()> {
    super::signal::init_logging();
    anyhow::ensure!(
        a.heartbeat_timeout_ms <= 100,
        "--heartbeat-timeout-ms must be at most 100"
    );
    anyhow::ensure!(a.tick_ms >= 1, "--tick-ms must be at least 1");
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    rt.block_on(async move {
        let bus = Bus::open(&a.bus)
            .await
            .context("cannot open the Zenoh session")?;
        let mut cfg = SelectorConfig {
            name: a.name,
            prefer: a.prefer,
            tick: Duration::from_millis(a.tick_ms),
            ..Default::default()
        };
        cfg.policy.nav_timeout_us = a.nav_timeout_ms * 1000;
        cfg.policy.heartbeat_timeout_us = a.heartbeat_timeout_ms * 1000;
        cfg.policy.min_dwell_us = a.min_dwell_ms * 1000;
        cfg.policy.variant_order = variant_order(&a.variant_order)?;
        let s = run_selector(&bus, cfg).await?;
        super::signal::shutdown().await;
        tracing::info!("stopping");
        drop(s);
        let _ = bus.session().close().await;
        Ok(())
    })
}

/// `--variant-order`: names separated by commas, or `none`.
fn variant_order(list: &str) -> anyhow::Result<Vec<String>> {
    if list.trim() == "none" {
        return Ok(Vec::new());
    }
    list.split(',')
        .map(|v| {
            let v = v.trim();
            common::keys::validate_name(v)
                .map(|_| v.to_string())
                .map_err(|e| anyhow::anyhow!("--variant-order: `{v}`: {e}"))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::variant_order;

    #[test]
    fn variant_order_lists_are_parsed_and_checked() {
        assert_eq!(
            variant_order("eskf, px4,thesis").unwrap(),
            ["eskf", "px4", "thesis"]
        );
        assert!(variant_order("none").unwrap().is_empty());
        let e = variant_order("eskf,,thesis").unwrap_err().to_string();
        assert!(e.contains("--variant-order"), "{e}");
    }
}
