//! `native bench-agents`: gradient updates per second of the collectors' agents (SAC, TD3)
//! on both engines at the collectors' sizes, on random minibatches. The engines alternate
//! round by round, so a busy machine slows both alike; the best round is kept.

use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::agent::{Agent, Minibatch};
use super::collect::{Algo, DefaultBackend};
use super::host::{CollectorEngine, HostSac, HostTd3};
use super::sac::{Sac, SacConfig};
use super::td3::{Td3, Td3Config};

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
