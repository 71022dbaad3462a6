//! The collector: trajectory boundaries and termination flags reach core correctly, the
//! conditioned mode keeps tasks apart, runs are deterministic and resume exactly.

use std::path::{Path, PathBuf};

use native::data::collect::{self, Algo, DefaultBackend, Mode, RunConfig, RunOptions, RunState};
use native::data::{read_task_data, TaskData};
use native::envs::{self, EnvName};
use native::mujoco;
use native::rl::host::CollectorEngine;

fn small(env: EnvName, tasks: Vec<usize>, mode: Mode, algo: Algo, steps: u64) -> RunConfig {
    let mut c = RunConfig::new(env, tasks, mode, algo, 11);
    c.steps_per_task = steps;
    c.random_steps = 150;
    c.update_after = 100;
    c.batch_size = 16;
    c.replay_capacity = 10_000;
    c.checkpoint_every = 0;
    c.sac.hidden = vec![16, 16];
    c.td3.hidden = vec![16, 16];
    c
}

fn out_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("macaw-data-collect-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn run(c: &RunConfig, out: &Path) -> Vec<TaskData> {
    let o = collect::run::<DefaultBackend>(
        c.clone(),
        &mujoco::default_models_dir(),
        out,
        RunOptions::default(),
    )
    .unwrap();
    o.files.iter().map(|p| read_task_data(p).unwrap()).collect()
}

/// Checks what every data file must satisfy against its own raw fields.
fn check_structure(d: &TaskData, max_len: usize) {
    let b = &d.buffer;
    let o = b.obs_dim;
    let gamma = d.meta.gamma;
    let mut start = 0;
    while start < b.len() {
        let e = d.episode[start];
        let end = d.episode.iter().position(|&x| x > e).unwrap_or(b.len());
        let l = end - start;
        assert!(l <= max_len);
        let terminated = b.terminals[end - 1] == 1.0;
        assert!(b.terminals[start..end - 1].iter().all(|&t| t == 0.0));
        if !terminated {
            assert_eq!(
                l, max_len,
                "a trajectory shorter than the limit must have terminated"
            );
        }
        // Inside a trajectory next_obs is the following obs; terminal_obs is next_obs at its end.
        for t in start..end - 1 {
            assert_eq!(
                b.next_obs[t * o..(t + 1) * o],
                b.obs[(t + 1) * o..(t + 2) * o]
            );
        }
        let last = &b.next_obs[(end - 1) * o..end * o];
        let mut acc = 0.0f64;
        for t in (start..end).rev() {
            assert_eq!(&b.terminal_obs[t * o..(t + 1) * o], last);
            acc = f64::from(b.rewards[t]) + gamma * acc;
            assert!((f64::from(b.mc_return[t]) - acc).abs() < 1e-3 * (1.0 + acc.abs()));
            let disc = if terminated {
                0.0
            } else {
                gamma.powi((end - t) as i32)
            };
            assert!((f64::from(b.terminal_discount[t]) - disc).abs() < 1e-6);
        }
        // train_step never decreases.
        assert!(d.train_step[start..end].windows(2).all(|w| w[0] <= w[1]));
        start = end;
    }
}

#[test]
fn terminations_and_time_limits_reach_core() {
    // Walker falls under random actions: episodes end by termination well before 200 steps.
    let c = small(
        EnvName::WalkerParams,
        vec![4],
        Mode::PerTask,
        Algo::Sac,
        300,
    );
    let d = run(&c, &out_dir("walker")).remove(0);
    assert!(d.len() >= 300);
    assert!(
        d.buffer.terminals.contains(&1.0),
        "walker terminated at least once"
    );
    check_structure(&d, envs::EPISODE_LEN);
    assert_eq!(d.meta.task, 4);
    assert_eq!(d.meta.algo, "sac");
    // Cheetah never terminates: 200-step trajectories, bootstrapped.
    let c = small(EnvName::CheetahVel, vec![2], Mode::PerTask, Algo::Td3, 400);
    let d = run(&c, &out_dir("cheetah")).remove(0);
    assert_eq!(d.len(), 400);
    assert_eq!(d.trajectories(), 2);
    assert!(d.buffer.terminals.iter().all(|&t| t == 0.0));
    check_structure(&d, envs::EPISODE_LEN);
    // The agent learnt during collection: train steps reach the update count.
    assert!(*d.train_step.last().unwrap() > 250);
}

#[test]
fn conditioned_mode_keeps_tasks_apart_and_is_deterministic() {
    let c = small(
        EnvName::CheetahVel,
        vec![0, 5, 9],
        Mode::Conditioned,
        Algo::Sac,
        400,
    );
    let a = run(&c, &out_dir("cond-a"));
    assert_eq!(a.len(), 3);
    for (d, task) in a.iter().zip([0, 5, 9]) {
        assert_eq!(d.meta.task, task);
        assert_eq!(d.meta.mode, "conditioned");
        assert_eq!(
            d.buffer.obs_dim, 20,
            "stored observations carry no conditioning"
        );
        assert_eq!(d.len(), 400);
        assert_eq!(d.trajectories(), 2);
        check_structure(d, envs::EPISODE_LEN);
        match d.meta.task_params {
            Some(native::TaskParams::Velocity { goal_velocity }) => {
                assert!((goal_velocity - 0.075 * (task + 1) as f64).abs() < 1e-12)
            }
            ref p => panic!("{p:?}"),
        }
    }
    // Round robin: task 5's first trajectory was collected after task 0's.
    assert!(a[1].train_step[0] > a[0].train_step[0] || a[1].train_step[0] == 0);
    // Same seed, same data; another seed, other data.
    let b = run(&c, &out_dir("cond-b"));
    assert_eq!(a, b);
    let mut c2 = c.clone();
    c2.seed = 12;
    let other = run(&c2, &out_dir("cond-c"));
    assert_ne!(a[0].buffer.obs, other[0].buffer.obs);
}

#[test]
fn resume_continues_exactly() {
    let runs = [
        (Algo::Sac, CollectorEngine::Host),
        (Algo::Td3, CollectorEngine::Host),
        (Algo::Sac, CollectorEngine::Tensor),
        (Algo::Td3, CollectorEngine::Tensor),
    ];
    for (algo, engine) in runs {
        let mut c = small(
            EnvName::CheetahVel,
            vec![1, 3],
            Mode::Conditioned,
            algo,
            600,
        );
        c.checkpoint_every = 2;
        c.engine = engine;
        // 64 rows: the host engine computes each update in two halves.
        c.batch_size = 64;
        let whole = run(&c, &out_dir("whole"));
        // Interrupted: 3 episodes, checkpoint after 2 (the third is lost with the "kill").
        let out = out_dir("resumed");
        let dir = mujoco::default_models_dir();
        let mut env = envs::make(c.env.mujoco().unwrap(), &dir, 1).unwrap();
        let mut s = RunState::<DefaultBackend>::new(c.clone(), &env).unwrap();
        s.run_episode(&mut env).unwrap();
        s.run_episode(&mut env).unwrap();
        s.save_checkpoint(&collect::checkpoint_path(&out, &c))
            .unwrap();
        s.run_episode(&mut env).unwrap();
        drop(s);
        // Without --resume an existing checkpoint is refused.
        let refused = collect::run::<DefaultBackend>(c.clone(), &dir, &out, RunOptions::default());
        assert!(refused.is_err());
        let o = collect::run::<DefaultBackend>(
            c.clone(),
            &dir,
            &out,
            RunOptions {
                resume: true,
                ..Default::default()
            },
        )
        .unwrap();
        assert_eq!(o.stats.env_steps, 800, "4 episodes after the checkpoint");
        assert!(
            !collect::checkpoint_path(&out, &c).exists(),
            "checkpoint removed when done"
        );
        let resumed: Vec<TaskData> = o.files.iter().map(|p| read_task_data(p).unwrap()).collect();
        assert_eq!(
            whole, resumed,
            "{algo:?} on {engine:?}: resumed data equals an uninterrupted run"
        );
        // A checkpoint of other settings is refused.
        let mut s = RunState::<DefaultBackend>::new(c.clone(), &env).unwrap();
        s.run_episode(&mut env).unwrap();
        let p = collect::checkpoint_path(&out, &c);
        s.save_checkpoint(&p).unwrap();
        let mut c3 = c.clone();
        c3.seed += 1;
        let mut s3 = RunState::<DefaultBackend>::new(c3, &env).unwrap();
        assert!(s3.load_checkpoint(&p).is_err());
        // So is one of the other engine, by name of the settings.
        let mut c4 = c.clone();
        c4.engine = match engine {
            CollectorEngine::Host => CollectorEngine::Tensor,
            CollectorEngine::Tensor => CollectorEngine::Host,
        };
        let mut s4 = RunState::<DefaultBackend>::new(c4, &env).unwrap();
        let err = s4.load_checkpoint(&p).unwrap_err().to_string();
        assert!(err.contains("other settings"), "{err}");
    }
}

/// The two engines collect the same kind of data: on the same seed the random-action
/// steps are identical, and afterwards the trajectories differ only by f32 rounding, which
/// grows with the chaotic dynamics (so only the first learned action is compared).
#[test]
fn host_and_tensor_engines_collect_alike() {
    let mut c = small(EnvName::CheetahVel, vec![1], Mode::PerTask, Algo::Td3, 400);
    c.random_steps = 250;
    c.update_after = 100;
    let host = run(&c, &out_dir("engine-host"));
    c.engine = CollectorEngine::Tensor;
    let tensor = run(&c, &out_dir("engine-tensor"));
    let (h, t) = (&host[0].buffer, &tensor[0].buffer);
    let (o, a) = (h.obs_dim, h.act_dim);
    assert_eq!(h.obs[..250 * o], t.obs[..250 * o], "random-action steps");
    let first = &h.actions[250 * a..251 * a];
    let other = &t.actions[250 * a..251 * a];
    for (x, y) in first.iter().zip(other) {
        assert!(
            (x - y).abs() < 1e-3,
            "first learned action: {first:?} vs {other:?}"
        );
    }
}
