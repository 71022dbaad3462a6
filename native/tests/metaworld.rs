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
    // The other worker's answer was read; the pool refuses further work instead of hanging.
    let again = mw.reset(&starts, &mut out).unwrap_err().to_string();
    assert!(again.contains("start a new one"), "{again}");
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

/// The default buffers' schedule: random actions first, the expert last, so the success rate
/// rises through each buffer; the files are written once, and kept with `resume`.
#[test]
fn expert_buffers_rise_from_random_to_the_expert() {
    use native::data::expert::{self, ExpertConfig};
    use native::data::format::{read_task_data_for, task_path};
    use native::envs::EnvName;

    // reach (whose expert needs the goal the observations hide), door-lock, door-unlock.
    let mut config = ExpertConfig::default_for(vec![39, 48, 49]);
    config.episodes_per_task = 9;
    let dir = std::env::temp_dir().join(format!("macaw-mw-data-{}", std::process::id()));
    let files = expert::collect_command(&config, &dir, false, Some(2)).unwrap();
    assert_eq!(files.len(), 3);
    let report: serde_json::Value = serde_json::from_slice(
        &std::fs::read(dir.join("metaworld-ml45").join(expert::REPORT_FILE)).unwrap(),
    )
    .unwrap();
    let records: Vec<expert::TaskRecord> = serde_json::from_value(report["tasks"].clone()).unwrap();
    let (mut first, mut last, mut ret_first, mut ret_last) = (0.0, 0.0, 0.0, 0.0);
    for r in &records {
        let (s0, r0) = expert::summary(r, 0, 3);
        let (s1, r1) = expert::summary(r, 6, 9);
        assert!(
            s1 >= 0.66,
            "{}: the expert end succeeded in {s1} of its episodes",
            r.class
        );
        first += s0 / 3.0;
        last += s1 / 3.0;
        ret_first += r0 / 3.0;
        ret_last += r1 / 3.0;
        assert_eq!(r.episodes[0].skill, 0.0);
        assert_eq!(r.episodes[8].skill, 1.0);
    }
    assert!(first <= 0.34, "random actions succeeded too often: {first}");
    assert!(last >= 0.66, "the expert end succeeded too rarely: {last}");
    assert!(
        ret_last > 2.0 * ret_first,
        "returns {ret_first} -> {ret_last}"
    );

    let data = read_task_data_for(
        &task_path(&dir, EnvName::MetaWorldMl45, 48),
        EnvName::MetaWorldMl45,
    )
    .unwrap();
    assert_eq!(data.len(), 9 * EPISODE_LEN);
    assert_eq!(data.trajectories(), 9);
    assert_eq!(data.buffer.obs_dim, OBS_DIM);
    assert!(data.buffer.actions.iter().all(|a| (-1.0..=1.0).contains(a)));
    assert!(data.train_step.windows(2).all(|w| w[1] == w[0] + 1));
    assert_eq!(data.meta.algo, expert::ALGO);
    let returns = data.trajectory_returns();
    assert!((returns[8] - records[1].episodes[8].ret).abs() < 1e-2 * returns[8].abs().max(1.0));

    // Written once: a second run refuses, and --resume keeps the files.
    let err = expert::collect_command(&config, &dir, false, Some(1)).unwrap_err();
    assert!(err.to_string().contains("--resume"), "{err}");
    assert!(expert::collect_command(&config, &dir, true, Some(1))
        .unwrap()
        .is_empty());
    std::fs::remove_dir_all(&dir).ok();

    // The same seed gives the same buffer, whichever tasks share the run.
    let mut one = ExpertConfig::default_for(vec![48]);
    one.episodes_per_task = 9;
    let mut mw = pool(1, 1);
    let again = expert::collect(&one, &mut mw, |_, _| {}).unwrap();
    assert_eq!(again[0].0.buffer, data.buffer);
}

/// Meta-training on Meta-World uses the Meta-World column of Tables 4 and 5, and its
/// evaluations report success rates; MT+FT runs as well.
#[test]
fn meta_training_on_metaworld_reports_success_rates() {
    use native::data::expert::{self, ExpertConfig};
    use native::envs::EnvName;
    use native::train::{self, Preset, TrainConfig, Variant};

    let dir = std::env::temp_dir().join(format!("macaw-mw-train-{}", std::process::id()));
    let mut config = ExpertConfig::default_for(vec![0, 1, 48]);
    config.episodes_per_task = 3;
    expert::collect_command(&config, &dir, false, Some(2)).unwrap();
    let models = native::mujoco::default_models_dir();
    for variant in [Variant::Macaw, Variant::MtFt] {
        let mut c = TrainConfig::new(
            EnvName::MetaWorldMl45,
            Preset::Smoke,
            variant,
            dir.clone(),
            0,
        )
        .with_tasks(vec![0, 1], vec![48]);
        assert_eq!(c.macaw.net.hidden, [300, 300, 300]);
        assert_eq!(c.macaw.outer.value_lr, 1e-6);
        if variant == Variant::Macaw {
            assert_eq!(c.macaw.inner.step_size_inits(), (1e-4, 1e-2));
            assert_eq!(c.macaw.loss.adv_coef_init, 1e-3);
            // Ten tasks per step in the paper; capped at the two training tasks here.
            assert_eq!(c.macaw.outer.tasks_per_step, 2);
        } else {
            assert_eq!(c.fine_tune.value_lr, 1e-6);
        }
        c.steps = 2;
        c.fine_tune.steps = 2;
        let run = dir.join(format!("run-{variant:?}"));
        let out = train::run(&c, &run, &models, false, true).unwrap();
        assert_eq!(out.evals.len(), 2);
        for e in &out.evals {
            for s in [e.adapted_success, e.unadapted_success] {
                let s = s.expect("a success rate on Meta-World");
                assert!((0.0..=1.0).contains(&s), "{s}");
            }
            assert!(e.adapted.is_finite() && e.unadapted.is_finite());
        }
        let csv = std::fs::read_to_string(run.join("eval.csv")).unwrap();
        assert!(csv.starts_with("step,adapted,unadapted,adapted_success,unadapted_success"));
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// SAC collects through a worker like on MuJoCo: 150-step episodes over successive setups,
/// the class in the metadata, and a resumed run equals an uninterrupted one.
#[test]
fn sac_collection_through_a_worker_resumes_exactly() {
    use native::data::collect::{
        self, Algo, DefaultBackend, Mode, RunConfig, RunOptions, RunState,
    };
    use native::data::read_task_data;
    use native::envs::metaworld::episodes::MetaWorldEpisodes;
    use native::envs::{EnvName, TaskParams};

    let mut c = RunConfig::new(
        EnvName::MetaWorldMl45,
        vec![48],
        Mode::PerTask,
        Algo::Sac,
        3,
    );
    c.steps_per_task = 3 * EPISODE_LEN as u64;
    c.random_steps = 150;
    c.update_after = 100;
    c.batch_size = 16;
    c.checkpoint_every = 0;
    c.sac.hidden = vec![16, 16];
    let models = native::mujoco::default_models_dir();
    let dir = std::env::temp_dir().join(format!("macaw-mw-sac-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let run = |out: &std::path::Path, resume: bool| {
        let opts = RunOptions {
            resume,
            ..Default::default()
        };
        let o = collect::run::<DefaultBackend>(c.clone(), &models, out, opts).unwrap();
        assert_eq!(o.files.len(), 1);
        read_task_data(&o.files[0]).unwrap()
    };
    let whole = run(&dir.join("whole"), false);
    assert_eq!(whole.len(), 3 * EPISODE_LEN);
    assert_eq!(whole.trajectories(), 3);
    assert!(whole.buffer.terminals.iter().all(|&t| t == 0.0));
    assert_eq!(whole.meta.algo, "sac");
    assert_eq!(
        whole.meta.task_params,
        Some(TaskParams::Class {
            index: 48,
            name: "door-lock-v3".into()
        })
    );
    // Successive episodes use successive setups: the door starts elsewhere.
    let first_obs = |e: usize| &whole.buffer.obs[e * EPISODE_LEN * OBS_DIM..][..OBS_DIM];
    assert_ne!(first_obs(0)[4..7], first_obs(1)[4..7]);

    // Interrupted after a checkpoint at one episode; the second is lost with the "kill".
    let out = dir.join("resumed");
    let mut env = MetaWorldEpisodes::start().unwrap();
    let mut s = RunState::<DefaultBackend>::new(c.clone(), &env).unwrap();
    let p = s.run_episode(&mut env).unwrap();
    assert!(p.success.is_some(), "Meta-World episodes report success");
    s.save_checkpoint(&collect::checkpoint_path(&out, &c))
        .unwrap();
    s.run_episode(&mut env).unwrap();
    drop(s);
    assert_eq!(
        run(&out, true),
        whole,
        "resumed data equals an uninterrupted run"
    );
    std::fs::remove_dir_all(&dir).ok();
}
