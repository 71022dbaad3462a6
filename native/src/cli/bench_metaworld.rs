//! `native bench-metaworld`: what the Meta-World worker protocol costs
//! ([`crate::envs::metaworld::bench`]).

use anyhow::Result;
use clap::Args;

/// Arguments of `native bench-metaworld`.
#[derive(Args, Debug, Clone)]
pub struct BenchMetaworldArgs {
    /// Environments (train classes 0..envs).
    #[arg(long, default_value_t = 8)]
    pub envs: usize,
    /// Worker processes (1 isolates the protocol's overhead).
    #[arg(long, default_value_t = 1)]
    pub workers: usize,
    /// Steps per environment (at most 150).
    #[arg(long, default_value_t = 150)]
    pub steps: usize,
    /// Print JSON instead of a sentence.
    #[arg(long)]
    pub json: bool,
}

/// `native bench-metaworld`.
pub fn run(a: &BenchMetaworldArgs) -> Result<()> {
    let b = crate::envs::metaworld::bench::bench(a.envs, a.workers, a.steps)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&b)?);
    } else {
        println!(
            "{} environments x {} steps: {:.0} steps/s through {} worker(s), {:.0} steps/s in \
             one Python process without the protocol; overhead {:.0} us per step",
            b.envs,
            b.steps,
            b.pool_steps_per_s,
            b.workers,
            b.python_steps_per_s,
            b.overhead_us_per_step
        );
    }
    Ok(())
}
