//! `meta-train` end to end on a tiny data set made here from random behaviour: the run
//! folder's files, and a killed-and-resumed run equal to an uninterrupted one.

mod support;

use std::path::{Path, PathBuf};

use native::data::format::task_path;
use native::envs::{self, EnvName};
use native::mujoco::default_models_dir;
use native::tools;
use native::train::{self, Preset, TrainConfig, Variant};
use support::tiny_run::{make_data, tiny_config, tmp};

#[test]
fn run_folder_and_resume() {
    let data = tmp("data");
    make_data(&data, EnvName::CheetahVel, &[0, 1, 2, 3]);
    let models = default_models_dir();

    let full_dir = tmp("full");
    let full = train::run(
        &tiny_config(data.clone(), 4),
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
        "checkpoint.safetensors",
        "losses.png",
        "returns.png",
    ] {
        assert!(full_dir.join(f).is_file(), "run folder has {f}");
    }
    assert_eq!(
        full.evals.iter().map(|e| e.step).collect::<Vec<_>>(),
        vec![0, 2, 4]
    );
    assert!(full
        .evals
        .iter()
        .all(|e| e.adapted.is_finite() && e.unadapted.is_finite()));

    // "Killed" after its checkpoint at step 2, then resumed to step 4.
    let part_dir = tmp("part");
    let mut cfg = tiny_config(data.clone(), 4);
    cfg.steps = 2;
    train::run(&cfg, &part_dir, &models, false, true).unwrap();
    let err = train::run(
        &tiny_config(data.clone(), 4),
        &part_dir,
        &models,
        false,
        true,
    )
    .unwrap_err();
    assert!(err.to_string().contains("--resume"), "{err}");
    // The interrupted run was configured for 2 steps; resuming it with 4 is another run.
    let err = train::run(
        &tiny_config(data.clone(), 4),
        &part_dir,
        &models,
        true,
        true,
    )
    .unwrap_err();
    assert!(err.to_string().contains("another configuration"), "{err}");
    std::fs::write(
        part_dir.join("config.json"),
        serde_json::to_string(&tiny_config(data.clone(), 4)).unwrap(),
    )
    .unwrap();
    let resumed = train::run(
        &tiny_config(data.clone(), 4),
        &part_dir,
        &models,
        true,
        true,
    )
    .unwrap();
    assert_eq!(
        resumed.model.params.to_host(),
        full.model.params.to_host(),
        "resumed == uninterrupted"
    );
    assert_eq!(resumed.evals, full.evals);
    assert!(!std::fs::read(part_dir.join("steps.csv"))
        .unwrap()
        .is_empty());

    // Export: the model file loads, one batch per test task.
    let export_dir = tmp("export");
    train::export(&full.model, &tiny_config(data.clone(), 4), &export_dir, 0).unwrap();
    let bytes = std::fs::read(export_dir.join("model.safetensors")).unwrap();
    macaw_core::model_file::from_bytes::<macaw_core::Cpu>(&bytes, &Default::default()).unwrap();
    assert!(export_dir.join("batches/task-2.safetensors").is_file());
}

#[test]
fn missing_data_says_how_to_collect() {
    let data = tmp("empty");
    let err = train::run(
        &tiny_config(data, 2),
        &tmp("nodata"),
        &default_models_dir(),
        false,
        true,
    )
    .unwrap_err();
    assert!(err.to_string().contains("collect"), "{err}");
}

fn tiny_multitask(data: PathBuf, steps: u64) -> TrainConfig {
    let mut c = tiny_config(data, steps);
    c.variant = Variant::MtFt;
    c.macaw = macaw_core::MacawConfig {
        net: macaw_core::config::NetConfig {
            layer_kind: macaw_core::LayerKind::Plain,
            advantage_head: false,
            ..c.macaw.net.clone()
        },
        ..c.macaw.clone()
    };
    c.fine_tune.steps = 3;
    c
}

#[test]
fn multitask_baseline_trains_resumes_and_evaluates() {
    let data = tmp("mt-data");
    make_data(&data, EnvName::CheetahVel, &[0, 1, 2, 3]);
    let models = default_models_dir();
    let full = train::run(
        &tiny_multitask(data.clone(), 4),
        &tmp("mt-full"),
        &models,
        false,
        true,
    )
    .unwrap();
    assert_eq!(
        full.model.info.task_one_hot, 3,
        "one-hot of the 3 training tasks"
    );
    assert_eq!(full.model.info.obs_dim, EnvName::CheetahVel.obs_dim() + 3);
    assert_eq!(full.evals.len(), 3);
    assert!(full.evals.iter().all(|e| e.adapted.is_finite()));
    // Fine-tuning changes the policy, so the adapted and unadapted returns differ.
    assert!(full.evals.iter().any(|e| e.adapted != e.unadapted));

    let part_dir = tmp("mt-part");
    let mut cfg = tiny_multitask(data.clone(), 2);
    train::run(&cfg, &part_dir, &models, false, true).unwrap();
    cfg.steps = 4;
    std::fs::write(
        part_dir.join("config.json"),
        serde_json::to_string(&cfg).unwrap(),
    )
    .unwrap();
    let resumed = train::run(&cfg, &part_dir, &models, true, true).unwrap();
    assert_eq!(resumed.model.params.to_host(), full.model.params.to_host());
    assert_eq!(resumed.evals, full.evals);

    // The multi-task model is evaluated through `eval` too: zero task part, fine-tuning.
    let export = tmp("mt-export");
    train::export(&full.model, &cfg, &export, 0).unwrap();
    let args = native::cli::eval::EvalArgs {
        model: Some(export.join("model.safetensors")),
        env: None,
        tasks: Some(vec![2]),
        rollouts: 1,
        batch_size: 16,
        data: data.clone(),
        batches: Some(export.join("batches")),
        adapt_on_tasks: None,
        adapt_window: None,
        out: None,
        force: false,
        json: true,
        seed: 0,
    };
    native::cli::eval::run(&models, &args).unwrap();
}

#[test]
fn adaptation_window_and_sparsity() {
    let (train_tasks, test_tasks) = train::sparse_split(3).unwrap();
    assert_eq!(train_tasks, vec![0, 16, 32]);
    assert_eq!(test_tasks.len(), 37);
    let (t10, _) = train::sparse_split(10).unwrap();
    assert_eq!(t10, (0..10).map(|i| 4 * i).collect::<Vec<_>>());
    assert_eq!(train::sparse_split(20).unwrap().0.len(), 20);
    assert!(train::sparse_split(7).is_err());
    let w: train::AdaptWindow = "last:1".parse().unwrap();
    assert_eq!(w.part, train::WindowPart::Last);
    assert!("best:3".parse::<train::AdaptWindow>().is_err());
    assert!("first:0".parse::<train::AdaptWindow>().is_err());
    let cfg = TrainConfig::new(
        EnvName::CheetahVel,
        Preset::Default,
        Variant::Macaw,
        "data".into(),
        0,
    )
    .with_tasks(train_tasks, test_tasks);
    assert_eq!(
        cfg.macaw.outer.tasks_per_step, 3,
        "no more tasks per step than tasks"
    );
    assert!(cfg.run_name().contains("tasks3"), "{}", cfg.run_name());

    // A run whose adaptation data is the last trajectory of each buffer: the inner batches
    // then come from its 30 transitions only, and the run differs from a whole-buffer run.
    let data = tmp("win-data");
    make_data(&data, EnvName::CheetahVel, &[0, 1, 2, 3]);
    let models = default_models_dir();
    let whole = train::run(
        &tiny_config(data.clone(), 2),
        &tmp("win-whole"),
        &models,
        false,
        true,
    )
    .unwrap();
    let mut cfg = tiny_config(data.clone(), 2);
    cfg.adaptation_window = Some(w);
    let windowed = train::run(&cfg, &tmp("win-last"), &models, false, true).unwrap();
    assert_ne!(
        windowed.model.params.to_host(),
        whole.model.params.to_host()
    );
    assert!(cfg.run_name().contains("adapt-last1"), "{}", cfg.run_name());
}

#[test]
fn eval_records_rollouts_export_and_finetune_report_returns() {
    let data = tmp("tools-data");
    make_data(&data, EnvName::CheetahVel, &[0, 1, 2, 3]);
    let models = default_models_dir();
    let run_dir = tmp("tools-run");
    let cfg = tiny_config(data.clone(), 2);
    let out = train::run(&cfg, &run_dir, &models, false, true).unwrap();

    // export from the run folder equals exporting the outcome.
    let export = tmp("tools-export");
    let exported_run = train::export_run(&run_dir, Some(&export), false).unwrap();
    assert_eq!(exported_run.dir, export);
    assert_eq!(exported_run.step, cfg.steps);
    let exported = tools::read_model(&export.join("model.safetensors")).unwrap();
    assert_eq!(exported.params.to_host(), out.model.params.to_host());

    // eval --out writes the pair of rollouts the demos read.
    let rec = tmp("tools-rec");
    let args = native::cli::eval::EvalArgs {
        model: Some(export.join("model.safetensors")),
        env: None,
        tasks: Some(vec![2, 3]),
        rollouts: 2,
        batch_size: 16,
        data: data.clone(),
        batches: None,
        adapt_on_tasks: None,
        adapt_window: None,
        out: Some(rec.clone()),
        force: false,
        json: true,
        seed: 0,
    };
    native::cli::eval::run(&models, &args).unwrap();
    for t in [2, 3] {
        for kind in ["adapted", "unadapted"] {
            let r = native::record::Rollout::load(
                &rec.join(format!("cheetah-vel-task{t}-{kind}.json")),
            )
            .unwrap();
            assert_eq!(r.policy, kind);
            assert_eq!(r.task, t);
            assert_eq!(r.rewards.len(), envs::EPISODE_LEN);
        }
    }
    // A second eval into the same folder keeps the first's rollouts unless forced.
    let err = format!("{:#}", native::cli::eval::run(&models, &args).unwrap_err());
    assert!(err.contains("already exists: pass --force"), "{err}");
    let forced = native::cli::eval::EvalArgs {
        force: true,
        ..args.clone()
    };
    native::cli::eval::run(&models, &forced).unwrap();
    // Errors name the problem.
    let bad = native::cli::eval::EvalArgs {
        model: Some(data.join("cheetah-vel/task-0.safetensors")),
        ..args.clone()
    };
    let err = format!("{:#}", native::cli::eval::run(&models, &bad).unwrap_err());
    assert!(err.contains("not a usable model file"), "{err}");
    let wrong_env = native::cli::eval::EvalArgs {
        env: Some("ant-dir".into()),
        ..args.clone()
    };
    let err = format!(
        "{:#}",
        native::cli::eval::run(&models, &wrong_env).unwrap_err()
    );
    assert!(err.contains("ant-dir"), "{err}");

    // Online fine-tuning: returns at 0 and after 2 trajectories, gradient steps after the
    // first (warm-up 1), finite; the step-0 return is the offline-adapted policy's.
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
    let buffers = train::load_buffers(&data, EnvName::CheetahVel, &[2]).unwrap();
    let curves = native::train::finetune::fine_tune_tasks(
        EnvName::CheetahVel,
        &models,
        &exported,
        &[2],
        &buffers,
        &settings,
    )
    .unwrap();
    assert_eq!(curves.len(), 1);
    let steps: Vec<u64> = curves[0].returns.iter().map(|r| r.0).collect();
    assert_eq!(steps, vec![0, 400]);
    assert!(curves[0].returns.iter().all(|r| r.1.is_finite()));
    assert_ne!(
        curves[0].returns[0].1, curves[0].returns[1].1,
        "training changed the policy"
    );

    // The authors' procedure: the same offline adaptation (equal step-0 return), nothing
    // changes during the 25 rounds of burn-in (the return after 26 trajectories, 5,200 steps,
    // is the step-0 one), and the first round of updates comes after the 27th trajectory.
    use native::train::finetune::{FineTuneOnline, Procedure};
    let authors = Procedure::Authors.settings(FineTuneOnline {
        report_at: vec![0, 5_200, 5_400],
        eval_rollouts: 1,
        seed: 0,
        offline_batch: 16,
        ..FineTuneOnline::default()
    });
    assert_eq!((authors.grad_steps, authors.warmup_trajectories), (100, 27));
    let curves_authors = native::train::finetune::fine_tune_tasks(
        EnvName::CheetahVel,
        &models,
        &exported,
        &[2],
        &buffers,
        &authors,
    )
    .unwrap();
    let r: Vec<(u64, f64)> = curves_authors[0].returns.clone();
    assert_eq!(r.iter().map(|x| x.0).collect::<Vec<_>>(), [0, 5_200, 5_400]);
    assert_eq!(r[0].1, curves[0].returns[0].1, "same offline adaptation");
    assert_eq!(r[1].1, r[0].1, "no update during the burn-in");
    assert_ne!(
        r[2].1, r[1].1,
        "the first round of updates changed the policy"
    );

    // Ablations of the authors' procedure (short: updates after the first trajectory, 3
    // value steps). Naming a setting's own value changes nothing, bit for bit; replacing
    // one changes the result.
    use native::train::finetune::{Ablation, AUTHORS_LR};
    let short = |ablation: Ablation| {
        let s = FineTuneOnline {
            report_at: vec![0, 400],
            grad_steps: 3,
            warmup_trajectories: 1,
            batch_size: 16,
            ablation,
            ..authors.clone()
        };
        native::train::finetune::fine_tune_tasks(
            EnvName::CheetahVel,
            &models,
            &exported,
            &[2],
            &buffers,
            &s,
        )
        .unwrap()[0]
            .returns[1]
            .1
    };
    let plain = short(Ablation::default());
    let own = short(Ablation {
        value_lr: Some(AUTHORS_LR),
        policy_lr: Some(AUTHORS_LR),
        policy_steps: Some(6),
        offline_in_pool: Some(false),
    });
    assert_eq!(own, plain, "the procedure's own settings, named");
    for changed in [
        Ablation {
            policy_lr: Some(1e-3),
            ..Ablation::default()
        },
        Ablation {
            offline_in_pool: Some(true),
            ..Ablation::default()
        },
        Ablation {
            policy_steps: Some(1),
            ..Ablation::default()
        },
    ] {
        assert_ne!(short(changed.clone()), plain, "{changed:?} changed nothing");
    }
}

#[test]
fn every_run_exports_into_its_run_folder() {
    let run = Path::new("runs/x");
    // Whatever the variant or split: `<run>/export`, never the committed models/<env>/.
    assert_eq!(train::default_export_dir(run), run.join("export"));
    let cfg = |variant| {
        TrainConfig::new(
            EnvName::CheetahVel,
            Preset::Default,
            variant,
            "data".into(),
            0,
        )
    };
    for v in [
        Variant::Macaw,
        Variant::MtFt,
        Variant::MetaBc,
        Variant::NoWt,
        Variant::FirstOrder,
    ] {
        cfg(v).validate().unwrap();
    }
    // Cheetah-Dir's two tasks fit one meta-batch; Cheetah-Vel-OOD reads Cheetah-Vel's files.
    let dir = TrainConfig::new(
        EnvName::CheetahDir,
        Preset::Default,
        Variant::Macaw,
        "data".into(),
        0,
    );
    assert_eq!(dir.macaw.outer.tasks_per_step, 2);
    dir.validate().unwrap();
    assert_eq!(
        task_path(Path::new("data"), EnvName::CheetahVelOod, 30),
        task_path(Path::new("data"), EnvName::CheetahVel, 30)
    );
}
