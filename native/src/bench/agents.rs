//! `native bench-agents`: gradient updates per second of the collectors' agents (SAC, TD3)
//! on both engines at the collectors' sizes, on random minibatches. The engines alternate
//! round by round, so a busy machine slows both alike; the best round is kept.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::data::collect::{Algo, DefaultBackend};
use crate::rl::agent::{Agent, Minibatch};
use crate::rl::host::{CollectorEngine, HostSac, HostTd3};
use crate::rl::sac::{Sac, SacConfig};
use crate::rl::td3::{Td3, Td3Config};

/// One agent on one engine.
#[derive(Clone, Debug, Serialize)]
pub struct AgentBenchRow {
    /// `sac` or `td3`.
    pub algo: String,
    /// `host` or `tensor`.
    pub engine: String,
    /// Milliseconds per update (best round).
    pub ms_per_update: f64,
    /// Updates per second (best round).
    pub updates_per_s: f64,
}

fn minibatch(n: usize, obs: usize, act: usize, rng: &mut ChaCha8Rng) -> Minibatch {
    let mut u = |k: usize| -> Vec<f32> { (0..k).map(|_| rng.random_range(-1.0..1.0)).collect() };
    Minibatch {
        len: n,
        obs: u(n * obs),
        actions: u(n * act),
        rewards: u(n),
        next_obs: u(n * obs),
        terminals: vec![0.0; n],
    }
}

fn agent(algo: Algo, engine: CollectorEngine, obs: usize, act: usize) -> Box<dyn Agent> {
    let rng = &mut ChaCha8Rng::seed_from_u64(0);
    let dev = Default::default();
    match (engine, algo) {
        (CollectorEngine::Host, Algo::Sac) => {
            Box::new(HostSac::new(obs, act, SacConfig::default(), rng))
        }
        (CollectorEngine::Host, Algo::Td3) => {
            Box::new(HostTd3::new(obs, act, Td3Config::default(), rng))
        }
        (CollectorEngine::Tensor, Algo::Sac) => Box::new(Sac::<DefaultBackend>::new(
            obs,
            act,
            SacConfig::default(),
            rng,
            &dev,
        )),
        (CollectorEngine::Tensor, Algo::Td3) => Box::new(Td3::<DefaultBackend>::new(
            obs,
            act,
            Td3Config::default(),
            rng,
            &dev,
        )),
    }
}

/// Times `updates` updates per round, `rounds` rounds, for every (algorithm, engine) pair at
/// observation size `obs`, action size `act` and batch `batch` (2 x 256 hidden), calling
/// `after_round` after each round (where the PyTorch side runs its round).
pub fn bench_agents(
    obs: usize,
    act: usize,
    batch: usize,
    updates: usize,
    rounds: usize,
    mut after_round: impl FnMut(),
) -> Vec<AgentBenchRow> {
    let pairs = [
        (Algo::Td3, CollectorEngine::Host),
        (Algo::Td3, CollectorEngine::Tensor),
        (Algo::Sac, CollectorEngine::Host),
        (Algo::Sac, CollectorEngine::Tensor),
    ];
    let mut agents: Vec<Box<dyn Agent>> =
        pairs.iter().map(|&(a, e)| agent(a, e, obs, act)).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let batches: Vec<Minibatch> = (0..8)
        .map(|_| minibatch(batch, obs, act, &mut rng))
        .collect();
    // Warm-up: allocations, the pool's threads, burn's first-use work.
    for a in &mut agents {
        for b in batches.iter().take(4) {
            a.update(b, &mut rng);
        }
    }
    let mut best = vec![f64::INFINITY; pairs.len()];
    for _ in 0..rounds {
        for (k, a) in agents.iter_mut().enumerate() {
            let t = Instant::now();
            for i in 0..updates {
                a.update(&batches[i % batches.len()], &mut rng);
            }
            best[k] = best[k].min(t.elapsed().as_secs_f64() / updates as f64);
        }
        after_round();
    }
    pairs
        .iter()
        .zip(best)
        .map(|(&(a, e), s)| AgentBenchRow {
            algo: a.as_str().into(),
            engine: e.as_str().into(),
            ms_per_update: s * 1e3,
            updates_per_s: 1.0 / s,
        })
        .collect()
}

/// The PyTorch side (`bench/pytorch/agents_torch.py`, 2 threads), one round per call of
/// [`TorchBench::round`], run with `.venv-torch/bin/python` or `$MACAW_TORCH_PYTHON`.
pub struct TorchBench {
    python: PathBuf,
    script: PathBuf,
    /// Best milliseconds per update so far, per algorithm.
    best: Vec<(String, f64)>,
    /// The first failure; later rounds are skipped.
    error: Option<String>,
}

impl TorchBench {
    /// The interpreter and script of this checkout; an error when the interpreter is missing.
    pub fn new() -> Result<Self, String> {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let python = std::env::var_os("MACAW_TORCH_PYTHON")
            .map_or_else(|| root.join(".venv-torch/bin/python"), PathBuf::from);
        if !python.exists() {
            return Err(format!(
                "--torch needs {} (run scripts/setup-torch.sh, or set MACAW_TORCH_PYTHON)",
                python.display()
            ));
        }
        Ok(Self {
            python,
            script: root.join("bench/pytorch/agents_torch.py"),
            best: Vec::new(),
            error: None,
        })
    }

    /// One round of `updates` updates per agent at these sizes; keeps the best times.
    pub fn round(&mut self, obs: usize, act: usize, batch: usize, updates: usize) {
        if self.error.is_some() {
            return;
        }
        let out = Command::new(&self.python)
            .arg(&self.script)
            .args(["--obs", &obs.to_string(), "--act", &act.to_string()])
            .args([
                "--batch",
                &batch.to_string(),
                "--updates",
                &updates.to_string(),
            ])
            .output();
        let script = &self.script;
        let parsed = out
            .map_err(|e| format!("cannot run {}: {e}", self.python.display()))
            .and_then(|o| {
                if o.status.success() {
                    serde_json::from_slice::<serde_json::Value>(&o.stdout)
                        .map_err(|e| format!("{}: unreadable output: {e}", script.display()))
                } else {
                    Err(format!(
                        "{} failed: {}",
                        script.display(),
                        String::from_utf8_lossy(&o.stderr).trim()
                    ))
                }
            });
        match parsed {
            Ok(v) => {
                for r in v["rows"].as_array().into_iter().flatten() {
                    let (Some(algo), Some(ms)) = (r["algo"].as_str(), r["ms_per_update"].as_f64())
                    else {
                        continue;
                    };
                    match self.best.iter_mut().find(|(a, _)| a == algo) {
                        Some(b) => b.1 = b.1.min(ms),
                        None => self.best.push((algo.to_string(), ms)),
                    }
                }
            }
            Err(e) => self.error = Some(e),
        }
    }

    /// The best time of each agent as a row of engine `pytorch`, or the first failure.
    pub fn rows(self) -> Result<Vec<AgentBenchRow>, String> {
        if let Some(e) = self.error {
            return Err(e);
        }
        Ok(self
            .best
            .into_iter()
            .map(|(algo, ms)| AgentBenchRow {
                algo,
                engine: "pytorch".into(),
                ms_per_update: ms,
                updates_per_s: 1e3 / ms,
            })
            .collect())
    }
}
