//! Behaviour of the task families on the real models: determinism, reset noise, task
//! parameters, termination, time limit, bad input, batching and recording.

use std::path::{Path, PathBuf};

use native::bench::pool::{BatchEnv, BatchStep};
use native::envs::{self, Env, EnvError, EnvName, Family, MujocoEnv, TaskParams, EPISODE_LEN};
use native::mujoco::{self, MujocoError};
use native::record::{self, Rollout, SimplePolicy};
use native::record::{RecordError, Recorder};

fn models() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/mjcf")
}

fn make(name: MujocoEnv, task: usize) -> Box<dyn Env> {
    envs::make(name, &models(), task).unwrap()
}

/// A fixed pseudo-random action sequence in [-1, 1].
fn actions(act_dim: usize, steps: usize, salt: u64) -> Vec<Vec<f32>> {
    let mut x = 0x9e37_79b9_7f4a_7c15u64 ^ salt;
    (0..steps)
        .map(|_| {
            (0..act_dim)
                .map(|_| {
                    x ^= x << 13;
                    x ^= x >> 7;
                    x ^= x << 17;
                    ((x >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0) as f32
                })
                .collect()
        })
        .collect()
}

fn run(env: &mut dyn Env, seed: u64, acts: &[Vec<f32>]) -> (Vec<f64>, Vec<f64>, Vec<f32>) {
    env.reset(seed);
    let mut rewards = Vec::new();
    for a in acts {
        rewards.push(env.step(a).unwrap().reward);
    }
    let mut state = env.qpos().to_vec();
    state.extend_from_slice(env.qvel());
    (rewards, state, env.observation().to_vec())
}

#[test]
fn models_have_the_documented_sizes() {
    for name in MujocoEnv::ALL {
        let env = make(name, 0);
        assert_eq!(env.observation().len(), name.obs_dim(), "{name}");
        let (nq, nv, dt) = match name {
            MujocoEnv::AntDir => (15, 14, 0.05),
            MujocoEnv::WalkerParams => (9, 9, 0.016),
            _ => (9, 9, 0.05),
        };
        assert_eq!((env.nq(), env.nv()), (nq, nv), "{name}");
        assert!((env.dt() - dt).abs() < 1e-12, "{name} dt {}", env.dt());
    }
}

#[test]
fn same_seed_same_episode_and_different_seed_differs() {
    for name in MujocoEnv::ALL {
        let acts = actions(name.act_dim(), 50, 1);
        let mut a = make(name, 1);
        let mut b = make(name, 1);
        let ra = run(a.as_mut(), 42, &acts);
        let rb = run(b.as_mut(), 42, &acts);
        assert_eq!(ra, rb, "{name}: same seed must give identical episodes");
        // The same env object, reset again, repeats itself too.
        let rc = run(a.as_mut(), 42, &acts);
        assert_eq!(ra, rc, "{name}: reset must fully restart");
        let rd = run(b.as_mut(), 43, &acts);
        assert_ne!(ra.1, rd.1, "{name}: another seed must give another start");
    }
}

#[test]
fn reset_noise_has_the_documented_size() {
    // (family, qpos half-width, qvel: Some(std) for Gaussian or None for uniform half-width)
    let cases = [
        (MujocoEnv::CheetahVel, 0.1, Some(0.1), 0.1),
        (MujocoEnv::AntDir, 0.1, Some(0.1), 0.1),
        (MujocoEnv::WalkerParams, 0.005, None, 0.005),
    ];
    for (name, qpos_w, qvel_std, qvel_w) in cases {
        let mut env = make(name, 0);
        let qpos0 = mujoco::load_model(&models().join(name.model_file()))
            .unwrap()
            .qpos0()
            .to_vec();
        let mut max_dq = 0.0f64;
        let mut vel = Vec::new();
        for s in 0..2000 {
            env.reset(s);
            for (q, m) in env.qpos().iter().zip(&qpos0) {
                max_dq = max_dq.max((q - m).abs());
            }
            vel.extend_from_slice(env.qvel());
        }
        // Uniform(-w, w): the extremes come close to w but never beyond.
        assert!(
            max_dq <= qpos_w && max_dq > qpos_w * 0.99,
            "{name}: qpos noise {max_dq}"
        );
        let mean = vel.iter().sum::<f64>() / vel.len() as f64;
        let std = (vel.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / vel.len() as f64).sqrt();
        match qvel_std {
            Some(sd) => assert!((std - sd).abs() < 0.05 * sd, "{name}: qvel std {std}"),
            None => {
                let max = vel.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                assert!(
                    max <= qvel_w && max > 0.99 * qvel_w,
                    "{name}: qvel max {max}"
                );
                // Uniform(-w, w) has std w / sqrt(3).
                assert!(
                    (std - qvel_w / 3f64.sqrt()).abs() < 0.05 * qvel_w,
                    "{name}: {std}"
                );
            }
        }
    }
}

#[test]
fn task_parameters_and_rewards_depend_on_the_task() {
    // Cheetah-Vel goals follow 0.075 (i + 1).
    let env = make(MujocoEnv::CheetahVel, 0);
    for t in [0, 7, 39] {
        assert_eq!(
            env.task_params_of(t).unwrap(),
            TaskParams::Velocity {
                goal_velocity: 0.075 * (t + 1) as f64
            }
        );
    }
    // Same trajectory, different task: the reward changes as the formula says.
    let acts = actions(6, 30, 2);
    let mut fwd = make(MujocoEnv::CheetahDir, 0);
    let mut bwd = make(MujocoEnv::CheetahDir, 1);
    let (rf, sf, _) = run(fwd.as_mut(), 5, &acts);
    let (rb, sb, _) = run(bwd.as_mut(), 5, &acts);
    assert_eq!(sf, sb, "the task must not change the physics");
    for ((f, b), a) in rf.iter().zip(&rb).zip(&acts) {
        let ctrl: f64 = a.iter().map(|&x| 0.05 * f64::from(x) * f64::from(x)).sum();
        // f = v - c, b = -v - c  =>  f + b = -2c.
        assert!((f + b + 2.0 * ctrl).abs() < 1e-9);
    }
    // Ant: 50 fixed directions, the same for every instance.
    let a1 = make(MujocoEnv::AntDir, 0);
    let a2 = make(MujocoEnv::AntDir, 3);
    for t in 0..50 {
        assert_eq!(a1.task_params_of(t).unwrap(), a2.task_params_of(t).unwrap());
    }
    assert_ne!(a1.task_params_of(0).unwrap(), a1.task_params_of(1).unwrap());
}

#[test]
fn walker_tasks_are_written_into_the_model() {
    let base = mujoco::load_model(&models().join("walker2d.xml")).unwrap();
    let mut env = envs::WalkerParams::new(base.clone(), 12).unwrap();
    let TaskParams::Physics(s) = env.task_params() else {
        panic!()
    };
    let m = env.model();
    for (i, (&v, &b)) in m.body_mass().iter().zip(base.body_mass()).enumerate() {
        assert_eq!(v, b * s.body_mass[i]);
    }
    for (i, (v, b)) in m.body_inertia().iter().zip(base.body_inertia()).enumerate() {
        for k in 0..3 {
            assert_eq!(v[k], b[k] * s.body_inertia[i][k]);
        }
    }
    for (i, (&v, &b)) in m.dof_damping().iter().zip(base.dof_damping()).enumerate() {
        assert_eq!(v, b * s.dof_damping[i]);
    }
    for (i, (v, b)) in m
        .geom_friction()
        .iter()
        .zip(base.geom_friction())
        .enumerate()
    {
        for k in 0..3 {
            assert_eq!(v[k], b[k] * s.geom_friction[i][k]);
        }
    }
    // The multipliers are not all one: the model really changed.
    assert!(m
        .body_mass()
        .iter()
        .zip(base.body_mass())
        .any(|(a, b)| a != b));
    assert!(m
        .geom_friction()
        .iter()
        .zip(base.geom_friction())
        .any(|(a, b)| a != b));

    // Switching tasks multiplies the *base* values (no compounding): going 12 -> 3 -> 12
    // gives back exactly the first model, and task 3 behaves like a fresh task-3 env.
    let acts = actions(6, 40, 3);
    let first = run(&mut env, 9, &acts);
    env.set_task(3).unwrap();
    let mut fresh3 = make(MujocoEnv::WalkerParams, 3);
    assert_eq!(run(&mut env, 9, &acts), run(fresh3.as_mut(), 9, &acts));
    env.set_task(12).unwrap();
    assert_eq!(run(&mut env, 9, &acts), first);
    // Different parameters give different physics.
    assert_ne!(run(fresh3.as_mut(), 9, &acts).1, first.1);
}

#[test]
fn termination_rules_fire_in_the_simulation() {
    // Walker with no action falls over within an episode.
    let mut w = make(MujocoEnv::WalkerParams, 0);
    w.reset(0);
    let mut fell = None;
    for t in 0..EPISODE_LEN {
        let s = w.step(&[0.0; 6]).unwrap();
        if s.terminated {
            fell = Some(t);
            break;
        }
    }
    let t = fell.expect("an unpowered walker must fall");
    let q = w.qpos();
    assert!(
        q[1] <= 0.8 || q[2].abs() >= 1.0,
        "terminated at step {t} with {q:?}"
    );

    // Ant: a torso below 0.2 m terminates; a normal standing start does not.
    let mut a = make(MujocoEnv::AntDir, 0);
    a.reset(0);
    assert!(!a.step(&[0.0; 8]).unwrap().terminated);
    let mut qpos = a.qpos().to_vec();
    let qvel = vec![0.0; a.nv()];
    qpos[2] = 1.5; // above 1.0
    a.set_state(&qpos, &qvel).unwrap();
    assert!(a.step(&[0.0; 8]).unwrap().terminated);

    // Cheetah never terminates, even upside down.
    let mut c = make(MujocoEnv::CheetahVel, 0);
    let mut qpos = vec![0.0; 9];
    qpos[2] = std::f64::consts::PI;
    c.set_state(&qpos, &[0.0; 9]).unwrap();
    for _ in 0..20 {
        assert!(!c.step(&[1.0; 6]).unwrap().terminated);
    }
}

#[test]
fn episodes_are_truncated_after_200_steps() {
    let mut env = make(MujocoEnv::CheetahVel, 0);
    env.reset(1);
    for t in 1..=EPISODE_LEN {
        let s = env.step(&[0.0; 6]).unwrap();
        assert_eq!(s.truncated, t == EPISODE_LEN, "step {t}");
        assert_eq!(s.done(), t == EPISODE_LEN);
    }
    assert_eq!(env.elapsed_steps(), EPISODE_LEN);
    env.reset(2);
    assert_eq!(env.elapsed_steps(), 0);
}

#[test]
fn bad_actions_are_typed_errors_and_change_nothing() {
    for name in MujocoEnv::ALL {
        let mut env = make(name, 0);
        env.reset(3);
        let before = (
            env.qpos().to_vec(),
            env.qvel().to_vec(),
            env.elapsed_steps(),
        );
        let n = name.act_dim();
        let short = vec![0.0; n - 1];
        let long = vec![0.0; n + 1];
        assert!(matches!(
            env.step(&short),
            Err(EnvError::ActionLength { expected, got, .. }) if expected == n && got == n - 1
        ));
        assert!(matches!(
            env.step(&long),
            Err(EnvError::ActionLength { .. })
        ));
        assert!(matches!(env.step(&[]), Err(EnvError::ActionLength { .. })));
        let mut nan = vec![0.0; n];
        nan[2] = f32::NAN;
        assert!(matches!(
            env.step(&nan),
            Err(EnvError::NonFiniteAction { index: 2, .. })
        ));
        let mut inf = vec![0.0; n];
        inf[0] = f32::INFINITY;
        assert!(matches!(
            env.step(&inf),
            Err(EnvError::NonFiniteAction { index: 0, .. })
        ));
        let after = (
            env.qpos().to_vec(),
            env.qvel().to_vec(),
            env.elapsed_steps(),
        );
        assert_eq!(before, after, "{name}: a rejected action must not step");
        // Large finite actions are fine (the actuators clamp them).
        assert!(env.step(&vec![100.0; n]).is_ok());
    }
}

#[test]
fn bad_states_tasks_names_and_files_are_typed_errors() {
    let mut env = make(MujocoEnv::AntDir, 0);
    assert!(matches!(
        env.set_state(&[0.0; 3], &[0.0; 14]),
        Err(EnvError::StateLength {
            what: "qpos",
            expected: 15,
            got: 3,
            ..
        })
    ));
    let mut q = env.qpos().to_vec();
    q[4] = f64::NAN;
    assert!(matches!(
        env.set_state(&q, &[0.0; 14]),
        Err(EnvError::NonFiniteState {
            what: "qpos",
            index: 4,
            ..
        })
    ));

    assert!(matches!(
        env.set_task(50),
        Err(EnvError::UnknownTask {
            task: 50,
            count: 50,
            ..
        })
    ));
    assert_eq!(env.task(), 0);
    assert!(matches!(
        env.task_params_of(99),
        Err(EnvError::UnknownTask { .. })
    ));
    assert!(matches!(
        envs::make(MujocoEnv::CheetahDir, &models(), 2),
        Err(EnvError::UnknownTask {
            task: 2,
            count: 2,
            ..
        })
    ));
    assert!(matches!(
        envs::make(MujocoEnv::CheetahVel, &models(), 40),
        Err(EnvError::UnknownTask { .. })
    ));

    let e = "cheetah-run".parse::<EnvName>().unwrap_err();
    assert!(matches!(e, EnvError::UnknownEnv(ref s) if s == "cheetah-run"));
    assert!(e.to_string().contains("cheetah-vel"), "{e}");
    for name in MujocoEnv::ALL {
        let parsed = name.as_str().parse::<EnvName>().unwrap();
        assert_eq!(parsed, EnvName::from(name));
        assert_eq!(parsed.family(), Family::Mujoco(name));
        assert_eq!(parsed.mujoco().unwrap(), name);
    }
    let e = EnvName::MetaWorldMl45.mujoco().unwrap_err();
    assert!(matches!(e, EnvError::NotMujoco(EnvName::MetaWorldMl45)));
    assert!(e.to_string().contains("Python workers"), "{e}");

    let missing = Path::new("/nonexistent/macaw-models");
    match envs::make(MujocoEnv::WalkerParams, missing, 0) {
        Err(EnvError::Mujoco(MujocoError::ModelNotFound { path })) => {
            assert_eq!(path, missing.join("walker2d.xml"))
        }
        Err(other) => panic!("expected ModelNotFound, got {other}"),
        Ok(_) => panic!("expected ModelNotFound, got an environment"),
    }
    // A file that is not a model: MuJoCo's parser error comes back as a value.
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
    let bad = dir.join("not_a_model.xml");
    std::fs::write(
        &bad,
        "<mujoco><worldbody><body><geom type='nonsense'/></body></worldbody></mujoco>",
    )
    .unwrap();
    assert!(matches!(
        mujoco::load_model(&bad),
        Err(MujocoError::LoadFailed { .. })
    ));
    // A model without the body the family needs.
    let empty = mujoco::load_model(&{
        let p = dir.join("empty.xml");
        std::fs::write(&p, "<mujoco/>").unwrap();
        p
    })
    .unwrap();
    assert!(matches!(
        envs::make_from_model(MujocoEnv::CheetahVel, empty, 0),
        Err(EnvError::Mujoco(MujocoError::MissingBody { .. }))
    ));
}

#[test]
fn library_is_the_expected_version() {
    mujoco::check_library().unwrap();
    assert_eq!(mujoco::linked_version(), mujoco::MUJOCO_VERSION);
}

#[test]
fn batch_equals_stepping_one_by_one() {
    let cases = [
        (MujocoEnv::CheetahVel, 2),
        (MujocoEnv::AntDir, 3),
        (MujocoEnv::WalkerParams, 1),
        (MujocoEnv::CheetahDir, 8), // more threads than environments
    ];
    for (name, threads) in cases {
        let tasks: Vec<usize> = (0..7).map(|t| t % name.num_tasks()).collect();
        let seeds: Vec<u64> = tasks.iter().map(|&t| 100 + t as u64).collect();
        let batch_envs = tasks.iter().map(|&t| make(name, t)).collect();
        let mut batch = BatchEnv::new(batch_envs, Some(threads)).unwrap();
        assert_eq!(batch.threads(), threads.min(7));
        let mut singles: Vec<Box<dyn Env>> = tasks.iter().map(|&t| make(name, t)).collect();
        let mut out = BatchStep::default();
        batch.reset(&seeds, &mut out).unwrap();
        let (od, ad) = (name.obs_dim(), name.act_dim());
        for (i, env) in singles.iter_mut().enumerate() {
            assert_eq!(env.reset(seeds[i]), &out.obs[i * od..(i + 1) * od]);
        }
        let acts = actions(ad * tasks.len(), 60, 4);
        for a in &acts {
            batch.step(a, &mut out).unwrap();
            for (i, env) in singles.iter_mut().enumerate() {
                let s = env.step(&a[i * ad..(i + 1) * ad]).unwrap();
                assert_eq!(s.obs, &out.obs[i * od..(i + 1) * od], "{name} env {i}");
                assert_eq!(s.reward, out.rewards[i]);
                assert_eq!(s.terminated, out.terminated[i]);
                assert_eq!(s.truncated, out.truncated[i]);
            }
        }
        // A bad action anywhere rejects the whole step and steps nobody.
        let before: Vec<Vec<f64>> = (0..batch.len())
            .map(|i| batch.with_env(i, |e| e.qpos().to_vec()))
            .collect();
        let mut bad = acts[0].clone();
        bad[ad * 3 + 1] = f32::NAN;
        assert!(matches!(
            batch.step(&bad, &mut out),
            Err(EnvError::NonFiniteAction { .. })
        ));
        assert!(matches!(
            batch.step(&bad[1..], &mut out),
            Err(EnvError::ActionLength { .. })
        ));
        let after: Vec<Vec<f64>> = (0..batch.len())
            .map(|i| batch.with_env(i, |e| e.qpos().to_vec()))
            .collect();
        // with_env reaches every environment, the workers' too.
        for (i, env) in singles.iter().enumerate() {
            assert_eq!(batch.with_env(i, |e| e.task()), env.task());
        }
        assert_eq!(before, after);
    }
    // One family per batch, at least one env.
    assert!(BatchEnv::new(Vec::new(), None).is_err());
    assert!(BatchEnv::new(
        vec![make(MujocoEnv::CheetahVel, 0), make(MujocoEnv::AntDir, 0)],
        None
    )
    .is_err());
}

#[test]
fn rollouts_round_trip_and_replay_exactly() {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
    for (name, task) in [
        (MujocoEnv::CheetahVel, 3),
        (MujocoEnv::AntDir, 6),
        (MujocoEnv::WalkerParams, 2),
    ] {
        let mut env = make(name, task);
        let r = record::record_episode(env.as_mut(), 7, EPISODE_LEN, SimplePolicy::Random).unwrap();
        assert!(r.steps > 0 && r.steps <= EPISODE_LEN);
        assert_eq!(r.qpos.len(), r.steps + 1);
        if name == MujocoEnv::CheetahVel {
            assert_eq!(r.steps, EPISODE_LEN, "cheetah episodes run the full length");
        }
        assert!(r.actions.iter().flatten().all(|a| (-1.0..=1.0).contains(a)));
        let path = dir.join(format!("rollout-{name}.json"));
        r.save(&path).unwrap();
        let back = Rollout::load(&path).unwrap();
        assert_eq!(back, r, "{name}: the file must round-trip exactly");
        let mut fresh = make(name, task);
        assert_eq!(back.replay_error(fresh.as_mut()).unwrap(), 0.0, "{name}");
        // Replaying on another task is refused.
        let mut other = make(name, task + 1);
        assert!(matches!(
            back.replay_error(other.as_mut()),
            Err(RecordError::Invalid(_))
        ));
    }
    // The zero policy records zeros.
    let mut env = make(MujocoEnv::CheetahDir, 0);
    let r = record::record_episode(env.as_mut(), 1, 10, SimplePolicy::Zero).unwrap();
    assert_eq!(r.steps, 10);
    assert!(r.actions.iter().flatten().all(|&a| a == 0.0));
    // A damaged file is a typed error.
    let path = dir.join("broken.json");
    std::fs::write(&path, "{\"format\": \"something else\"}").unwrap();
    assert!(matches!(
        Rollout::load(&path),
        Err(RecordError::Parse { .. })
    ));
    let mut r2 = r.clone();
    r2.rewards.pop();
    r2.save(&path).unwrap();
    assert!(matches!(Rollout::load(&path), Err(RecordError::Invalid(_))));
    assert!(matches!(
        Rollout::load(&dir.join("does-not-exist.json")),
        Err(RecordError::Read { .. })
    ));
    let _ = Recorder::for_episode(env.as_ref());
}
