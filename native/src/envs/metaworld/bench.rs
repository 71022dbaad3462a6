//! `native bench-metaworld`: what the worker protocol costs. Steps the same environments with
//! the same actions twice: through a [`MetaWorld`] pool from `native`, and in one Python
//! process that calls the environments directly (no protocol). Both count environment steps
//! per second over all environments; with one worker the difference per step is the
//! protocol's overhead (framing, pipes, the copy into numpy and back).

use std::io::Write;
use std::process::Command;
use std::time::Instant;

use rand::{Rng, SeedableRng};
use serde::Serialize;

use super::{EpisodeStart, MetaWorld, MetaWorldError, MetaWorldStep, PoolConfig, ACT_DIM};

/// One measurement.
#[derive(Clone, Debug, Serialize)]
pub struct MetaWorldBench {
    /// Environments (train classes 0..envs, setup 0).
    pub envs: usize,
    /// Worker processes of the pool.
    pub workers: usize,
    /// Steps of each environment.
    pub steps: usize,
    /// Environment steps per second through the pool.
    pub pool_steps_per_s: f64,
    /// Environment steps per second in one Python process without the protocol.
    pub python_steps_per_s: f64,
    /// Microseconds per environment step added by the protocol, (1 / pool - 1 / python)
    /// scaled by the workers (meaningful with one worker).
    pub overhead_us_per_step: f64,
}

const DIRECT: &str = r#"
import os, pickle, sys, time, warnings
import numpy as np
warnings.filterwarnings("ignore")
from metaworld.env_dict import ALL_V3_ENVIRONMENTS
cache = pickle.load(open(os.path.join(sys.prefix, "macaw-cache", "ml45-seed0.pkl"), "rb"))
names = cache["train"] + cache["test"]
n, steps = int(sys.argv[2]), int(sys.argv[3])
actions = np.fromfile(sys.argv[1], dtype="<f4").reshape(steps, n, 4).astype(np.float64)
envs = []
for t in range(n):
    env = ALL_V3_ENVIRONMENTS[names[t]]()
    env.set_task(cache["setups"][names[t]][0])
    env.reset(seed=0)
    envs.append(env)
t0 = time.perf_counter()
for s in range(steps):
    for i, env in enumerate(envs):
        env.step(actions[s, i])
print(n * steps / (time.perf_counter() - t0))
"#;

/// Times `envs` environments for `steps` steps (at most one episode of 150) both ways.
pub fn bench(envs: usize, workers: usize, steps: usize) -> Result<MetaWorldBench, MetaWorldError> {
    let steps = steps.clamp(1, super::EPISODE_LEN);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let actions: Vec<f32> = (0..steps * envs * ACT_DIM)
        .map(|_| rng.random_range(-1.0f32..1.0))
        .collect();
    let mut config = PoolConfig::new(envs);
    config.workers = workers;
    let python = config.python.clone();
    let mut pool = MetaWorld::start(&config)?;
    let starts: Vec<EpisodeStart> = (0..envs)
        .map(|task| EpisodeStart {
            task,
            setup: 0,
            seed: 0,
        })
        .collect();
    let mut out = MetaWorldStep::default();
    pool.reset(&starts, &mut out)?;
    let t0 = Instant::now();
    for chunk in actions.chunks_exact(envs * ACT_DIM) {
        pool.step(chunk, &mut out)?;
    }
    let pool_rate = (envs * steps) as f64 / t0.elapsed().as_secs_f64();
    pool.close()?;

    let file = std::env::temp_dir().join(format!("macaw-mw-bench-{}.f32", std::process::id()));
    let io = |e: std::io::Error| MetaWorldError::Usage(format!("benchmark scratch file: {e}"));
    let mut f = std::fs::File::create(&file).map_err(io)?;
    for a in &actions {
        f.write_all(&a.to_le_bytes()).map_err(io)?;
    }
    drop(f);
    let output = Command::new(&python)
        .args(["-c", DIRECT])
        .arg(&file)
        .arg(envs.to_string())
        .arg(steps.to_string())
        .output()
        .map_err(|source| MetaWorldError::Spawn {
            python: python.clone(),
            source,
        })?;
    let _ = std::fs::remove_file(&file);
    let text = String::from_utf8_lossy(&output.stdout);
    let python_rate: f64 = text.trim().parse().map_err(|_| MetaWorldError::Worker {
        worker: 0,
        message: format!(
            "the direct Python loop failed: {}",
            String::from_utf8_lossy(&output.stderr)
        ),
    })?;
    let workers = workers.min(envs).max(1);
    Ok(MetaWorldBench {
        envs,
        workers,
        steps,
        pool_steps_per_s: pool_rate,
        python_steps_per_s: python_rate,
        overhead_us_per_step: (workers as f64 / pool_rate - 1.0 / python_rate) * 1e6,
    })
}
