//! Offline PEARL learns on the core's synthetic family (a point that must reach a goal it
//! does not observe): after inferring z from 256 transitions of each held-out task, its
//! policy beats the same learner trained with blank contexts (a z-free policy) by a margin.
//! Its checkpoints restore the learner exactly; `pearl-train`'s run folder, resume and
//! PEARL+FT work end to end on a tiny MuJoCo data set. All of it on both engines, and the
//! host engine's steps follow the tensor engine's up to f32 rounding.

mod support;

use macaw_core::batch::TaskBuffer;
use macaw_core::synthetic::PointGoal;
use native::pearl::agent::PearlAgent;
use native::pearl::encoder::ContextSpec;
use native::pearl::engine::{Learner, PearlEngine};
use native::pearl::host::HostPearl;
use native::pearl::learner::{PearlConfig, PearlLearner};
use native::pearl::train::{sample_batch, step_rng, PearlBackend};
use rand::SeedableRng;

const ENGINES: [PearlEngine; 2] = [PearlEngine::Host, PearlEngine::Tensor];

const SPEC: ContextSpec = ContextSpec {
    obs_dim: 2,
    act_dim: 2,
    next_obs: false,
};

fn config() -> PearlConfig {
    PearlConfig {
        hidden: vec![64, 64],
        encoder_hidden: vec![64, 64],
        lr: 1e-3,
        context_size: 64,
        batch_size: 128,
        ..PearlConfig::default()
    }
}

fn buffers(family: &PointGoal) -> Vec<TaskBuffer> {
    (0..family.tasks)
        .map(|t| family.behaviour_buffer(t, 50, 0.99, 0))
        .collect()
}

/// Trains with `cfg` on `engine` for `steps` steps on the family's training tasks (with
/// blank contexts if `blind`), handing each step's number and losses to `on_step`.
fn train_with(
    engine: PearlEngine,
    cfg: &PearlConfig,
    family: &PointGoal,
    all: &[TaskBuffer],
    steps: u64,
    blind: bool,
    mut on_step: impl FnMut(u64, &native::pearl::learner::PearlStats),
) -> Learner {
    let train: Vec<TaskBuffer> = family
        .train_tasks()
        .iter()
        .map(|&t| all[t].clone())
        .collect();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let mut learner = Learner::new(engine, cfg.clone(), SPEC, &mut rng).unwrap();
    for step in 0..steps {
        let mut rng = step_rng(0, step);
        let batch = sample_batch(cfg, &SPEC, &train, blind, &mut rng).unwrap();
        let stats = learner.step(&batch, &mut rng).unwrap();
        assert!(stats.is_finite(), "step {step}: {stats:?}");
        on_step(step, &stats);
    }
    learner
}

/// Trains with the test configuration on `engine` for `steps` steps (blank contexts if
/// `blind`).
fn train(
    engine: PearlEngine,
    family: &PointGoal,
    all: &[TaskBuffer],
    steps: u64,
    blind: bool,
) -> Learner {
    train_with(engine, &config(), family, all, steps, blind, |_, _| {})
}

/// Mean return on the held-out tasks, z inferred from 256 transitions of each (blank ones
/// if `blind`).
fn held_out_return(family: &PointGoal, all: &[TaskBuffer], agent: &PearlAgent, blind: bool) -> f32 {
    let mut rng = rand::rngs::StdRng::seed_from_u64(7);
    let tasks = family.test_tasks();
    let mut sum = 0.0;
    for &t in &tasks {
        let idx = all[t].uniform_indices(256, &mut rng);
        let z = if blind {
            agent.infer(&vec![0.0; 256 * SPEC.width()]).unwrap()
        } else {
            agent.infer_from(&all[t], &idx).unwrap()
        };
        let mut actor = agent.actor(&z).unwrap();
        sum += family.rollout(t, &mut actor).unwrap();
    }
    sum / tasks.len() as f32
}

/// The mean action gap ([`native::pearl::learner::PearlStats::action_gap`]) of the last 20
/// of `steps` steps with `bc_weight` on `engine`.
fn late_action_gap(
    engine: PearlEngine,
    family: &PointGoal,
    all: &[TaskBuffer],
    steps: u64,
    bc_weight: f64,
) -> f64 {
    let cfg = PearlConfig {
        bc_weight,
        ..config()
    };
    let mut late = Vec::new();
    train_with(engine, &cfg, family, all, steps, false, |step, stats| {
        assert!(stats.action_gap >= 0.0, "{stats:?}");
        if step + 20 >= steps {
            late.push(stats.action_gap);
        }
    });
    late.iter().sum::<f64>() / late.len() as f64
}

#[test]
fn a_behaviour_cloning_term_keeps_the_policy_near_the_data() {
    let family = PointGoal::default();
    let all = buffers(&family);
    for engine in ENGINES {
        let plain = late_action_gap(engine, &family, &all, 300, 0.0);
        let cloned = late_action_gap(engine, &family, &all, 300, 10.0);
        eprintln!("{engine:?}: action gap {cloned:.4} with bc_weight 10, {plain:.4} without");
        // Measured: 0.358 against 0.479 (host), 0.359 against 0.479 (tensor); the
        // behaviour's own noise bounds how near it gets.
        assert!(
            cloned + 0.06 < plain,
            "{engine:?}: with bc_weight 10 the policy should sit nearer the data's actions: gap {cloned:.4} against {plain:.4} without"
        );
    }
}

#[test]
fn offline_pearl_beats_a_z_free_policy_on_held_out_goals() {
    let family = PointGoal::default();
    let all = buffers(&family);
    let steps = 1500;
    for engine in ENGINES {
        let pearl = train(engine, &family, &all, steps, false).agent().unwrap();
        let blind = train(engine, &family, &all, steps, true).agent().unwrap();
        let with_z = held_out_return(&family, &all, &pearl, false);
        let without = held_out_return(&family, &all, &blind, true);
        eprintln!("{engine:?}: held-out return: PEARL {with_z:.2}, z-free {without:.2}");
        // Measured: -6.65 vs -20.03 (host), -6.67 vs -20.03 (tensor); an episode from the
        // origin to a goal at distance 1 returns about -4.5 at best.
        assert!(
            with_z > without + 5.0,
            "{engine:?}: PEARL {with_z:.2} should beat the z-free policy {without:.2} by 5"
        );
    }
}

#[test]
fn a_restored_checkpoint_continues_exactly() {
    let family = PointGoal {
        tasks: 8,
        ..PointGoal::default()
    };
    let all = buffers(&family);
    for engine in ENGINES {
        restored_checkpoint_continues_exactly(engine, &family, &all);
    }
}

fn restored_checkpoint_continues_exactly(
    engine: PearlEngine,
    family: &PointGoal,
    all: &[TaskBuffer],
) {
    let mut learner = train(engine, family, all, 3, false);
    let bytes = learner.save().unwrap();
    let mut restored = Learner::load(&bytes).unwrap();
    assert_eq!(restored.engine(), engine);
    assert_eq!(restored.steps(), 3);
    let train_bufs: Vec<TaskBuffer> = family
        .train_tasks()
        .iter()
        .map(|&t| all[t].clone())
        .collect();
    for step in 3..5 {
        let batch = |rng: &mut _| sample_batch(&config(), &SPEC, &train_bufs, false, rng).unwrap();
        let (mut r1, mut r2) = (step_rng(0, step), step_rng(0, step));
        let a = learner.step(&batch(&mut r1), &mut r1).unwrap();
        let b = restored.step(&batch(&mut r2), &mut r2).unwrap();
        assert_eq!(a, b, "{engine:?} step {step}");
    }
    assert_eq!(learner.policy_params(), restored.policy_params());
    assert_eq!(
        learner.target_value_params(),
        restored.target_value_params()
    );
    // A truncated checkpoint is an error, not a panic.
    let err = Learner::load(&bytes[..bytes.len() / 2])
        .err()
        .expect("a truncated checkpoint must not load");
    assert!(err.to_string().contains("corrupt"), "{engine:?}: {err}");
}

#[test]
fn a_batch_of_the_wrong_shape_is_an_error() {
    let family = PointGoal {
        tasks: 8,
        ..PointGoal::default()
    };
    let all = buffers(&family);
    let mut rng = step_rng(0, 0);
    let mut batch = sample_batch(&config(), &SPEC, &all, false, &mut rng).unwrap();
    batch.rewards.pop();
    let mut learner =
        PearlLearner::<PearlBackend>::new(config(), SPEC, &mut rng, &Default::default()).unwrap();
    let err = learner.step(&batch, &mut rng).unwrap_err();
    assert!(err.to_string().contains("other sizes"), "{err}");
    let mut host = HostPearl::new(config(), SPEC, &mut rng).unwrap();
    let err = host.step(&batch, &mut rng).unwrap_err();
    assert!(
        err.to_string().contains("other sizes"),
        "host engine: {err}"
    );
    // And an agent refuses a z of the wrong size.
    let agent = learner.agent().unwrap();
    assert!(agent.actor(&[0.0; 3]).is_err());
    // The folded policy acts like the policy on [obs, z]: tanh of the mean half.
    let z = [0.3, -0.2, 0.1, 0.5, -0.4];
    let obs = [0.2f32, -0.6];
    let mut actor = agent.actor(&z).unwrap();
    let folded = actor.act(&obs).unwrap();
    let input: Vec<f32> = obs.iter().chain(&z).copied().collect();
    let out = learner
        .policy
        .forward(native::rl::nets::tensor2(input, 7, &Default::default()));
    let direct: Vec<f32> = native::rl::nets::to_vec(out)[..2]
        .iter()
        .map(|m| m.tanh())
        .collect();
    for (a, b) in folded.iter().zip(&direct) {
        assert!((a - b).abs() < 1e-5, "{folded:?} vs {direct:?}");
    }
}

fn tiny_run_config(
    engine: PearlEngine,
    data: std::path::PathBuf,
    steps: u64,
) -> native::pearl::train::PearlTrainConfig {
    use native::envs::EnvName;
    let mut c = native::pearl::train::PearlTrainConfig::new(
        EnvName::CheetahVel,
        native::train::Preset::Smoke,
        data,
        3,
    );
    c.pearl.hidden = vec![16];
    c.pearl.encoder_hidden = vec![16];
    c.pearl.tasks_per_step = 2;
    c.pearl.context_size = 16;
    c.pearl.batch_size = 16;
    c.train_tasks = vec![0, 1, 3];
    c.test_tasks = vec![2];
    c.eval_batch = 16;
    c.final_rollouts = 2;
    c.steps = steps;
    c.engine = engine;
    c
}

/// `pearl-train` on `engine` in a fresh run folder (returned): its files and evaluations, the
/// refusal to continue without `--resume`, a resume from the checkpoint at step 2 that ends
/// where the uninterrupted run does, and PEARL+FT from its checkpoint.
fn run_resume_and_fine_tune(
    engine: PearlEngine,
    data: &std::path::Path,
    models: &std::path::Path,
) -> std::path::PathBuf {
    use native::envs::EnvName;
    use native::pearl::train::{checkpoint_path, run};
    use support::tiny_run::tmp;
    let data = data.to_path_buf();
    let models = models.to_path_buf();
    let full_dir = tmp(&format!("pearl-full-{}", engine.as_str()));
    let full = run(
        &tiny_run_config(engine, data.clone(), 4),
        &full_dir,
        &models,
        false,
        true,
    )
    .unwrap();
    for f in [
        "config.json",
        "steps.csv",
        "eval.csv",
        "checkpoint.bin",
        "losses.png",
        "returns.png",
        "final.json",
    ] {
        assert!(full_dir.join(f).is_file(), "{engine:?}: run folder has {f}");
    }
    assert_eq!(
        full.evals.iter().map(|e| e.step).collect::<Vec<_>>(),
        vec![0, 2, 4]
    );
    assert!(full.last.adapted.is_finite() && full.last.unadapted.is_finite());

    // "Killed" after its checkpoint at step 2, resumed to step 4: the same learner.
    let part_dir = tmp(&format!("pearl-part-{}", engine.as_str()));
    run(
        &tiny_run_config(engine, data.clone(), 2),
        &part_dir,
        &models,
        false,
        true,
    )
    .unwrap();
    let err = run(
        &tiny_run_config(engine, data.clone(), 4),
        &part_dir,
        &models,
        false,
        true,
    )
    .err()
    .unwrap();
    assert!(err.to_string().contains("--resume"), "{err}");
    std::fs::write(
        part_dir.join("config.json"),
        serde_json::to_string(&tiny_run_config(engine, data.clone(), 4)).unwrap(),
    )
    .unwrap();
    let resumed = run(
        &tiny_run_config(engine, data.clone(), 4),
        &part_dir,
        &models,
        true,
        true,
    )
    .unwrap();
    assert_eq!(
        resumed.learner.policy_params(),
        full.learner.policy_params(),
        "{engine:?}: resumed == uninterrupted"
    );
    assert_eq!(resumed.evals, full.evals);
    assert_eq!(resumed.last, full.last);

    // PEARL+FT: returns at 0 and after 2 trajectories, training after the first.
    let settings = native::train::finetune::FineTuneOnline {
        report_at: vec![0, 400],
        grad_steps: 3,
        warmup_trajectories: 1,
        batch_size: 16,
        offline_batch: 16,
        eval_rollouts: 1,
        seed: 0,
        ..Default::default()
    };
    let buffers = native::train::load_buffers(&data, EnvName::CheetahVel, &[2]).unwrap();
    let ckpt = std::fs::read(checkpoint_path(&full_dir)).unwrap();
    assert_eq!(Learner::load(&ckpt).unwrap().engine(), engine);
    let curves = native::pearl::finetune::fine_tune_tasks(
        EnvName::CheetahVel,
        &models,
        &ckpt,
        &[2],
        &buffers,
        &settings,
    )
    .unwrap();
    let steps: Vec<u64> = curves[0].returns.iter().map(|r| r.0).collect();
    assert_eq!(steps, vec![0, 400]);
    assert!(curves[0].returns.iter().all(|r| r.1.is_finite()));
    assert_ne!(
        curves[0].returns[0].1, curves[0].returns[1].1,
        "{engine:?}: training changed the policy"
    );
    full_dir
}

#[test]
fn pearl_train_run_folder_resume_and_fine_tuning() {
    use native::envs::EnvName;
    use native::pearl::train::checkpoint_path;
    use support::tiny_run::{make_data, tmp};
    let data = tmp("pearl-data");
    make_data(&data, EnvName::CheetahVel, &[0, 1, 2, 3]);
    let models = native::mujoco::default_models_dir();

    let [full_dir, _] = ENGINES.map(|engine| run_resume_and_fine_tune(engine, &data, &models));
    // `finetune --algo pearl` refuses a family the run was not trained on.
    let args = native::cli::finetune::FinetuneArgs {
        algo: native::cli::finetune::FinetuneAlgo::Pearl,
        model: Some(checkpoint_path(&full_dir)),
        env: Some("ant-dir".into()),
        tasks: None,
        report_at: vec![0],
        eval_rollouts: 1,
        data: data.clone(),
        out: None,
        force: false,
        seed: 0,
        procedure: Default::default(),
        ablation: Default::default(),
    };
    let err = native::cli::finetune::run(&models, &args).unwrap_err();
    assert!(
        format!("{err:#}").contains("trained on cheetah-vel"),
        "{err:#}"
    );
    // The authors' procedure is MACAW's: asked of PEARL, an error that says so.
    let authors = native::cli::finetune::FinetuneArgs {
        env: None,
        procedure: native::train::finetune::Procedure::Authors,
        ..args
    };
    let err = native::cli::finetune::run(&models, &authors).unwrap_err();
    assert!(format!("{err:#}").contains("--procedure"), "{err:#}");
    // A corrupt checkpoint is an error that says what it is.
    let ckpt = std::fs::read(checkpoint_path(&full_dir)).unwrap();
    let buffers = native::train::load_buffers(&data, EnvName::CheetahVel, &[2]).unwrap();
    let settings = native::train::finetune::FineTuneOnline {
        eval_rollouts: 1,
        ..Default::default()
    };
    let err = native::pearl::finetune::fine_tune_tasks(
        EnvName::CheetahVel,
        &models,
        &ckpt[..100],
        &[2],
        &buffers,
        &settings,
    )
    .err()
    .unwrap();
    assert!(format!("{err:#}").contains("PEARL checkpoint"), "{err:#}");
}

#[test]
fn bad_configurations_and_folders_are_errors() {
    let mut rng = step_rng(0, 0);
    // Both engines refuse it with the same message.
    let bad = |c: PearlConfig, rng: &mut _| {
        let [host, tensor] = ENGINES.map(|e| {
            Learner::new(e, c.clone(), SPEC, rng)
                .err()
                .expect("a bad configuration must be refused")
                .to_string()
        });
        assert_eq!(host, tensor);
        host
    };
    let zero_width = bad(
        PearlConfig {
            hidden: vec![64, 0],
            ..config()
        },
        &mut rng,
    );
    assert!(zero_width.contains("positive widths"), "{zero_width}");
    let gamma = bad(
        PearlConfig {
            gamma: 1.5,
            ..config()
        },
        &mut rng,
    );
    assert!(gamma.contains("at most 1"), "{gamma}");
    let next = bad(
        PearlConfig {
            next_obs_in_context: true,
            ..config()
        },
        &mut rng,
    );
    assert!(next.contains("next observations"), "{next}");

    // A folder that holds another kind of run is not taken over.
    let dir = support::tiny_run::tmp("pearl-other-kind");
    std::fs::write(dir.join("config.json"), r#"{"variant": "macaw"}"#).unwrap();
    let err = native::pearl::train::run(
        &tiny_run_config(PearlEngine::Host, dir.clone(), 2),
        &dir,
        &native::mujoco::default_models_dir(),
        false,
        true,
    )
    .err()
    .unwrap();
    assert!(err.to_string().contains("another kind of run"), "{err}");
}

/// The library's PEARL+FT refuses, naming it, every setting of MACAW's fine-tuning it does not
/// have, before it reads the checkpoint (so an empty one serves here).
#[test]
fn pearl_fine_tuning_names_the_settings_it_does_not_support() {
    use native::train::finetune::{Ablation, FineTuneOnline, Procedure};
    let models = native::mujoco::default_models_dir();
    let refused = |settings: FineTuneOnline| {
        let err = native::pearl::finetune::fine_tune_tasks(
            native::envs::EnvName::CheetahVel,
            &models,
            &[],
            &[],
            &[],
            &settings,
        )
        .expect_err("an unsupported setting must be refused");
        format!("{err:#}")
    };
    let ablated = |ablation: Ablation| FineTuneOnline {
        ablation,
        ..Default::default()
    };
    let cases = [
        (
            ablated(Ablation {
                value_lr: Some(1e-4),
                ..Default::default()
            }),
            "ablation.value_lr",
        ),
        (
            ablated(Ablation {
                policy_lr: Some(1e-4),
                ..Default::default()
            }),
            "ablation.policy_lr",
        ),
        (
            ablated(Ablation {
                policy_steps: Some(3),
                ..Default::default()
            }),
            "ablation.policy_steps",
        ),
        (
            ablated(Ablation {
                offline_in_pool: Some(false),
                ..Default::default()
            }),
            "ablation.offline_in_pool",
        ),
        (
            FineTuneOnline {
                procedure: Procedure::Authors,
                ..Default::default()
            },
            "procedure",
        ),
    ];
    for (settings, name) in cases {
        let err = refused(settings);
        assert!(
            err.contains(&format!("does not support the setting `{name}`")),
            "{name}: {err}"
        );
    }
    // The settings both fine-tunings have pass the check (the empty checkpoint is then the
    // error).
    let both = FineTuneOnline {
        grad_steps: 3,
        warmup_trajectories: 1,
        ..Default::default()
    };
    assert!(native::pearl::finetune::check_settings(&both).is_ok());
}

/// Relative distance of `host` from `tensor`: ||host - tensor|| / ||tensor - start||, how far
/// the engines drifted apart against how far the tensor engine's updates moved.
fn relative_gap(start: &[f32], tensor: &[f32], host: &[f32]) -> f64 {
    assert_eq!(start.len(), host.len());
    let (mut gap, mut moved) = (0.0f64, 0.0f64);
    for ((&s, &t), &h) in start.iter().zip(tensor).zip(host) {
        gap += f64::from(h - t).powi(2);
        moved += f64::from(t - s).powi(2);
    }
    assert!(moved > 0.0, "the steps moved the parameters");
    (gap / moved).sqrt()
}

/// Every network's parameters of a tensor-engine learner: encoder, policy, Q1, Q2, V, V's
/// target.
fn tensor_nets(l: &PearlLearner<PearlBackend>) -> [Vec<f32>; 6] {
    [
        l.encoder.mlp.flat_params(),
        l.policy.flat_params(),
        l.critics.q1.flat_params(),
        l.critics.q2.flat_params(),
        l.value.flat_params(),
        l.target_value.flat_params(),
    ]
}

/// The same of a host-engine learner.
fn host_nets(l: &HostPearl) -> [Vec<f32>; 6] {
    [
        l.encoder.thetas.concat(),
        l.policy.thetas.concat(),
        l.critics.q1.thetas.concat(),
        l.critics.q2.thetas.concat(),
        l.value.thetas.concat(),
        l.target_value.thetas.concat(),
    ]
}

/// The host engine against the tensor engine, from the same seed on the same batches with
/// generators in the same state: the same initial networks (exactly), the same losses per
/// step and the same parameters after the steps, up to f32 rounding. Two configurations:
/// the test one, and one with next observations in the context, the behaviour-cloning term
/// and terminal transitions.
#[test]
fn the_host_engine_follows_the_tensor_engine() {
    let family = PointGoal {
        tasks: 8,
        ..PointGoal::default()
    };
    let all = buffers(&family);
    let plain = (config(), SPEC);
    let spec_next = ContextSpec {
        next_obs: true,
        ..SPEC
    };
    let varied = (
        PearlConfig {
            next_obs_in_context: true,
            bc_weight: 2.0,
            tasks_per_step: 3,
            ..config()
        },
        spec_next,
    );
    for (cfg, spec) in [plain, varied] {
        let dev = Default::default();
        let mut tensor = PearlLearner::<PearlBackend>::new(
            cfg.clone(),
            spec,
            &mut rand_chacha::ChaCha8Rng::seed_from_u64(5),
            &dev,
        )
        .unwrap();
        let mut host = HostPearl::new(
            cfg.clone(),
            spec,
            &mut rand_chacha::ChaCha8Rng::seed_from_u64(5),
        )
        .unwrap();
        let start = tensor_nets(&tensor);
        assert_eq!(start, host_nets(&host), "the same initial networks");
        let steps = 8;
        let mut worst = (0.0f64, "");
        for step in 0..steps {
            let mut r = step_rng(1, step);
            let mut batch = sample_batch(&cfg, &spec, &all, false, &mut r).unwrap();
            if cfg.bc_weight > 0.0 {
                // Every fifth transition terminal.
                batch.terminals.iter_mut().step_by(5).for_each(|d| *d = 1.0);
            }
            let (mut r1, mut r2) = (r.clone(), r);
            let a = tensor.step(&batch, &mut r1).unwrap();
            let b = host.step(&batch, &mut r2).unwrap();
            assert_eq!(r1, r2, "step {step}: the same generator use");
            let pairs = [
                ("q_loss", a.q_loss, b.q_loss),
                ("v_loss", a.v_loss, b.v_loss),
                ("policy_loss", a.policy_loss, b.policy_loss),
                ("kl", a.kl, b.kl),
                ("q_data", a.q_data, b.q_data),
                ("q_policy", a.q_policy, b.q_policy),
                ("log_pi", a.log_pi, b.log_pi),
                ("action_gap", a.action_gap, b.action_gap),
            ];
            for (name, x, y) in pairs {
                let scale = 1.0 + x.abs().max(y.abs());
                if (x - y).abs() / scale > worst.0 {
                    worst = ((x - y).abs() / scale, name);
                }
                let tol = 1e-4 * scale;
                assert!(
                    (x - y).abs() <= tol,
                    "step {step} {name}: tensor {x} vs host {y} (next obs {})",
                    spec.next_obs
                );
            }
        }
        assert_eq!(host.steps(), steps);
        eprintln!(
            "next obs {}: largest loss difference {:.2e} ({})",
            spec.next_obs, worst.0, worst.1
        );
        let names = ["encoder", "policy", "Q1", "Q2", "V", "V target"];
        let (t_end, h_end) = (tensor_nets(&tensor), host_nets(&host));
        for (k, name) in names.iter().enumerate() {
            let gap = relative_gap(&start[k], &t_end[k], &h_end[k]);
            eprintln!("next obs {}: {name} relative gap {gap:.2e}", spec.next_obs);
            assert!(
                gap < 1e-3,
                "{name}: relative gap {gap} (next obs {})",
                spec.next_obs
            );
        }
    }
}
