//! The Meta-World workers: the protocol carries numbers exactly, trajectories stepped
//! through `native` equal trajectories stepped directly in Python, and a dead worker or a
//! missing package is an error that says so. Needs `.venv-metaworld` (scripts/setup-metaworld.sh).

use std::io::Write;
use std::process::Command;
use std::time::{Duration, Instant};

use native::envs::metaworld::{
    self, EpisodeStart, MetaWorld, MetaWorldError, MetaWorldStep, PoolConfig, ACT_DIM, EPISODE_LEN,
    OBS_DIM,
};
use rand::{Rng, SeedableRng};

fn pool(envs: usize, workers: usize) -> MetaWorld {
    let mut config = PoolConfig::new(envs);
    config.workers = workers;
    MetaWorld::start(&config).unwrap_or_else(|e| {
        panic!("starting the Meta-World workers failed (run scripts/setup-metaworld.sh): {e}")
    })
}

#[test]
fn protocol_carries_numbers_exactly() {
    let mut mw = pool(3, 2);
    assert_eq!(mw.num_envs(), 3);
    assert_eq!(mw.class_names().len(), 50);
    assert_eq!(mw.class_names()[45], "bin-picking-v3");
    assert_eq!(mw.setups_per_class(), 50);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let mut values = vec![
        0.0f32,
        -0.0,
        f32::MIN_POSITIVE,
        1e-45,
        f32::MAX,
        f32::MIN,
        1.0 / 3.0,
    ];
    values.extend((0..1000).map(|_| rng.random_range(-1e6f32..1e6)));
    let back = mw.echo(&values).unwrap();
    assert_eq!(back.len(), values.len());
    for (a, b) in values.iter().zip(&back) {
        assert_eq!(f64::from(*a).to_bits(), b.to_bits(), "{a} came back as {b}");
    }
    mw.close().unwrap();
}

/// Steps through the pool, and the same episodes in a Python process that drives
/// `metaworld` itself; observations, rewards and success flags must be bit-identical.
#[test]
fn trajectories_equal_python_stepped_directly() {
    let starts = [
        EpisodeStart {
            task: 45,
            setup: 3,
            seed: 7,
        },
        EpisodeStart {
            task: 48,
            setup: 0,
            seed: 1,
        },
        EpisodeStart {
            task: 0,
            setup: 49,
            seed: 123,
        },
    ];
    let steps = 25;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
    // Some actions outside [-1, 1]: the clipping must agree too.
    let actions: Vec<f32> = (0..steps * starts.len() * ACT_DIM)
        .map(|_| rng.random_range(-1.3f32..1.3))
        .collect();

    let mut mw = pool(starts.len(), 2);
    let mut out = MetaWorldStep::default();
    mw.reset(&starts, &mut out).unwrap();
    let mut ours: Vec<f64> = out.obs.clone();
    for t in 0..steps {
        let a = &actions[t * starts.len() * ACT_DIM..][..starts.len() * ACT_DIM];
        mw.step(a, &mut out).unwrap();
        for i in 0..starts.len() {
            ours.extend_from_slice(&out.obs[i * OBS_DIM..][..OBS_DIM]);
            ours.push(out.rewards[i]);
            ours.push(f64::from(u8::from(out.success[i])));
        }
    }
    mw.close().unwrap();

    let dir = std::env::temp_dir().join(format!("macaw-mw-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let action_file = dir.join("actions.f32");
    let mut f = std::fs::File::create(&action_file).unwrap();
    for a in &actions {
        f.write_all(&a.to_le_bytes()).unwrap();
    }
    drop(f);
    let script = r#"
import os, pickle, sys, warnings
import numpy as np
warnings.filterwarnings("ignore")
from metaworld.env_dict import ALL_V3_ENVIRONMENTS
cache = pickle.load(open(os.path.join(sys.prefix, "macaw-cache", "ml45-seed0.pkl"), "rb"))
names = cache["train"] + cache["test"]
starts = [tuple(map(int, s.split(":"))) for s in sys.argv[2].split(",")]
steps = int(sys.argv[3])
actions = np.fromfile(sys.argv[1], dtype="<f4").reshape(steps, len(starts), 4)
envs, rows = [], []
for task, setup, seed in starts:
    env = ALL_V3_ENVIRONMENTS[names[task]]()
    env.set_task(cache["setups"][names[task]][setup])
    obs, _ = env.reset(seed=seed)
    envs.append(env)
    rows.append(obs)
for t in range(steps):
    for i, env in enumerate(envs):
        obs, r, _, _, info = env.step(actions[t, i].astype(np.float64))
        rows.append(np.concatenate([obs, [r, info["success"]]]))
sys.stdout.buffer.write(np.concatenate(rows).astype("<f8").tobytes())
"#;
    let spec: Vec<String> = starts
        .iter()
        .map(|s| format!("{}:{}:{}", s.task, s.setup, s.seed))
        .collect();
    let output = Command::new(metaworld::default_python())
        .arg("-c")
        .arg(script)
        .arg(&action_file)
        .arg(spec.join(","))
        .arg(steps.to_string())
        .output()
        .unwrap();
    std::fs::remove_dir_all(&dir).ok();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let theirs: Vec<f64> = output
        .stdout
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
        .collect();
    assert_eq!(ours.len(), theirs.len());
    let first_diff = ours
        .iter()
        .zip(&theirs)
        .position(|(a, b)| a.to_bits() != b.to_bits());
    assert_eq!(first_diff, None, "the trajectories differ");
    // The episodes moved: not all observations equal the first.
    assert!(ours[OBS_DIM * starts.len()..]
        .chunks(OBS_DIM)
        .any(|o| o != &ours[..OBS_DIM]));
}

#[test]
fn episodes_end_after_150_steps_and_bad_calls_are_errors() {
    let mut mw = pool(2, 1);
    let mut out = MetaWorldStep::default();
    let zero = vec![0.0f32; 2 * ACT_DIM];
    let err = mw.step(&zero, &mut out).unwrap_err().to_string();
    assert!(err.contains("reset before stepping"), "{err}");
    let starts = [EpisodeStart {
        task: 46,
        setup: 0,
        seed: 0,
    }; 2];
    let bad = [EpisodeStart {
        task: 50,
        setup: 0,
        seed: 0,
    }; 2];
    assert!(matches!(
        mw.reset(&bad, &mut out),
        Err(MetaWorldError::Usage(_))
    ));
    assert!(matches!(
        mw.reset(&starts[..1], &mut out),
        Err(MetaWorldError::Usage(_))
    ));
    mw.reset(&starts, &mut out).unwrap();
    let mut expert = Vec::new();
    mw.expert_actions(&mut expert).unwrap();
    assert_eq!(expert.len(), 2 * ACT_DIM);
    assert!(expert.iter().all(|a| a.is_finite()));
    assert!(matches!(
        mw.step(&zero[..3], &mut out),
        Err(MetaWorldError::Usage(_))
    ));
    let mut nan = zero.clone();
    nan[1] = f32::NAN;
    assert!(matches!(
        mw.step(&nan, &mut out),
        Err(MetaWorldError::Usage(_))
    ));
    for t in 0..EPISODE_LEN {
        mw.step(&zero, &mut out).unwrap();
        assert_eq!(out.truncated, t + 1 == EPISODE_LEN);
    }
    // Both slots ran the same setup with the same seed and actions.
    assert_eq!(out.obs[..OBS_DIM], out.obs[OBS_DIM..]);
    assert!(mw.step(&zero, &mut out).is_err(), "a step past the end");
    mw.reset(&starts, &mut out).unwrap();
    mw.step(&zero, &mut out).unwrap();
}

#[test]
fn a_killed_worker_is_an_error_not_a_hang() {
    let mut mw = pool(2, 2);
    let mut out = MetaWorldStep::default();
    let starts = [EpisodeStart {
        task: 3,
        setup: 1,
        seed: 0,
    }; 2];
    mw.reset(&starts, &mut out).unwrap();
    let pid = mw.worker_pids()[1];
    assert!(Command::new("kill")
        .args(["-9", &pid.to_string()])
        .status()
        .unwrap()
        .success());
    let t0 = Instant::now();
    let err = mw.step(&[0.0; 2 * ACT_DIM], &mut out).unwrap_err();
    assert!(t0.elapsed() < Duration::from_secs(10));
    assert!(
        matches!(err, MetaWorldError::WorkerDied { worker: 1, .. }),
        "{err}"
    );
    assert!(err.to_string().contains("signal: 9"), "{err}");
}

#[test]
fn a_missing_python_or_package_is_named() {
    let mut config = PoolConfig::new(1);
    config.python = "/nonexistent/python".into();
    let err = MetaWorld::start(&config).err().unwrap().to_string();
    assert!(err.contains("setup-metaworld.sh"), "{err}");
    // A Python without metaworld (the system's, checked to lack it first).
    let lacks = Command::new("python3")
        .args(["-c", "import metaworld"])
        .output()
        .is_ok_and(|o| !o.status.success());
    if lacks {
        config.python = which("python3");
        let err = MetaWorld::start(&config).err().unwrap().to_string();
        assert!(err.contains("cannot import metaworld"), "{err}");
        assert!(err.contains("setup-metaworld.sh"), "{err}");
    }
}

fn which(program: &str) -> std::path::PathBuf {
    let out = Command::new("sh")
        .args(["-c", &format!("command -v {program}")])
        .output()
        .unwrap();
    String::from_utf8(out.stdout).unwrap().trim().into()
}
