//! `native bench-agents`: gradient updates per second of the collectors' agents (SAC, TD3)
//! on the host and the tensor engine ([`crate::bench::agents`]), optionally beside
//! PyTorch's.

use anyhow::{bail, Result};
use clap::Args;

use crate::bench::agents::{bench_agents, TorchBench};

/// Arguments of `native bench-agents`.
#[derive(Args, Debug, Clone)]
pub struct BenchAgentsArgs {
    /// Observation size (default: Cheetah-Vel's 20 plus its conditioning feature).
    #[arg(long, default_value_t = 21)]
    pub obs: usize,
    /// Action size.
    #[arg(long, default_value_t = 6)]
    pub act: usize,
    /// Minibatch rows.
    #[arg(long, default_value_t = 256)]
    pub batch: usize,
    /// Updates per round (1 to 100,000).
    #[arg(long, default_value_t = 200)]
    pub updates: usize,
    /// Rounds; the best is reported (1 to 100).
    #[arg(long, default_value_t = 3)]
    pub rounds: usize,
    /// Also time PyTorch's TD3 and SAC (bench/pytorch/agents_torch.py, 2 threads) after
    /// each round, with `.venv-torch/bin/python` (scripts/setup-torch.sh) or
    /// `$MACAW_TORCH_PYTHON`.
    #[arg(long)]
    pub torch: bool,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// `native bench-agents`.
pub fn run(a: &BenchAgentsArgs) -> Result<()> {
    let (obs, act, batch, updates) = (a.obs, a.act, a.batch, a.updates);
    for (name, v, max) in [
        ("--obs", obs, 4096),
        ("--act", act, 4096),
        ("--batch", batch, 65_536),
        ("--updates", updates, 100_000),
        ("--rounds", a.rounds, 100),
    ] {
        if v == 0 || v > max {
            bail!("{name} must be in 1..={max}, got {v}");
        }
    }
    let mut pytorch = a
        .torch
        .then(TorchBench::new)
        .transpose()
        .map_err(anyhow::Error::msg)?;
    let mut rows = bench_agents(obs, act, batch, updates, a.rounds, || {
        if let Some(t) = pytorch.as_mut() {
            t.round(obs, act, batch, updates);
        }
    });
    if let Some(t) = pytorch {
        rows.extend(t.rows().map_err(anyhow::Error::msg)?);
    }
    rows.sort_by(|x, y| x.algo.cmp(&y.algo).reverse());
    if a.json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
        return Ok(());
    }
    println!("| agent | engine | ms per update | updates/s | speed vs PyTorch |");
    println!("|---|---|---|---|---|");
    for r in &rows {
        let torch_ms = rows
            .iter()
            .find(|t| t.algo == r.algo && t.engine == "pytorch")
            .map(|t| t.ms_per_update);
        let ratio = torch_ms.map_or("-".to_string(), |t| format!("{:.2}x", t / r.ms_per_update));
        println!(
            "| {} | {} | {:.2} | {:.0} | {ratio} |",
            r.algo, r.engine, r.ms_per_update, r.updates_per_s
        );
    }
    Ok(())
}
