//! The `native` command line. Run `cargo run -p native -- --help`.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Parser, Subcommand, ValueEnum};
use serde_json::json;

use native::args::env_parser;
use native::bench::{self, BenchRow};
use native::envs::{self, EnvName};
use native::limits;
use native::mujoco;
use native::record::{self, Rollout, SimplePolicy};

/// The exit statuses of every command, shown by `--help`.
const EXIT_STATUS: &str = "Exit status: 0 when the command did what it was asked; 1 for an \
error, said in one line on stderr that starts with `error:` (bad input, a missing file, a \
refused overwrite, a failed check such as --single-task-check or `report --check`); 2 for \
a command line that does not parse (an unknown flag, a missing or invalid value).";

#[derive(Parser)]
#[command(
    name = "native",
    about = "macaw: MACAW task families on MuJoCo",
    version,
    after_help = EXIT_STATUS
)]
struct Cli {
    /// Folder with half_cheetah.xml, ant.xml, walker2d.xml (default: $MACAW_MJCF_DIR or the
    /// repository's models/mjcf).
    #[arg(long, global = true)]
    models_dir: Option<PathBuf>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print each family's dimensions, timing, tasks and train/test split.
    EnvInfo {
        /// Only this family.
        #[arg(long, value_parser = env_parser())]
        env: Option<EnvName>,
        /// Print the task parameters of every task too.
        #[arg(long)]
        tasks: bool,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Record one episode (qpos/qvel per step, actions, rewards) to a JSON file.
    Rollout {
        /// Task family (a MuJoCo one).
        #[arg(long, value_parser = env_parser())]
        env: EnvName,
        /// Task id within the family (see `env-info --tasks`).
        #[arg(long)]
        task: usize,
        /// Output JSON file (the rollout format of native/src/record.rs).
        #[arg(long)]
        out: PathBuf,
        /// Replace the output file if it exists.
        #[arg(long)]
        force: bool,
        /// Reset seed (also seeds the random policy).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// What chooses the actions: uniform random or all zeros.
        #[arg(long, value_enum, default_value_t = PolicyArg::Random)]
        policy: PolicyArg,
        /// At most this many steps (the episode also stops when it terminates; at most
        /// 1,000,000).
        #[arg(long, default_value_t = envs::EPISODE_LEN)]
        steps: usize,
    },
    /// Re-simulate a recorded rollout and print the largest deviation from the file.
    Replay {
        /// Rollout file written by `rollout` or `eval --out`.
        #[arg(long)]
        file: PathBuf,
    },
    /// Environment steps per second: bare physics, one environment, a batch over all cores.
    BenchEnvs {
        /// Seconds per measurement (finite, positive, at most 3,600).
        #[arg(long, default_value_t = 2.0)]
        seconds: f64,
        /// Threads for the batch (default: one per core; at most 1,024).
        #[arg(long)]
        threads: Option<usize>,
        /// Rounds of each measurement; the best is reported (1 to 100).
        #[arg(long, default_value_t = 3)]
        repeat: usize,
        /// Only this family (default: cheetah-vel, ant-dir, walker-params).
        #[arg(long, value_parser = env_parser())]
        env: Option<EnvName>,
        /// Also time gymnasium's environments through the .venv-check Python
        /// (scripts/setup-python-check.sh).
        #[arg(long)]
        gym: bool,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Gradient updates per second of the collectors' agents (SAC, TD3) on the host and the
    /// tensor engine, at the collectors' sizes (2 x 256 hidden).
    BenchAgents {
        /// Observation size (default: Cheetah-Vel's 20 plus its conditioning feature).
        #[arg(long, default_value_t = 21)]
        obs: usize,
        /// Action size.
        #[arg(long, default_value_t = 6)]
        act: usize,
        /// Minibatch rows.
        #[arg(long, default_value_t = 256)]
        batch: usize,
        /// Updates per round (1 to 100,000).
        #[arg(long, default_value_t = 200)]
        updates: usize,
        /// Rounds; the best is reported (1 to 100).
        #[arg(long, default_value_t = 3)]
        rounds: usize,
        /// Also time PyTorch's TD3 and SAC (bench/pytorch/agents_torch.py, 2 threads) after
        /// each round, with `.venv-torch/bin/python` (scripts/setup-torch.sh) or
        /// `$MACAW_TORCH_PYTHON`.
        #[arg(long)]
        torch: bool,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// What the Meta-World worker protocol costs: environment steps per second through the
    /// pool and in one Python process without it (needs scripts/setup-metaworld.sh).
    BenchMetaworld {
        /// Environments (train classes 0..envs).
        #[arg(long, default_value_t = 8)]
        envs: usize,
        /// Worker processes (1 isolates the protocol's overhead).
        #[arg(long, default_value_t = 1)]
        workers: usize,
        /// Steps per environment (at most 150).
        #[arg(long, default_value_t = 150)]
        steps: usize,
        /// Print JSON instead of a sentence.
        #[arg(long)]
        json: bool,
    },
    /// Offline data: train SAC/TD3 agents and save their whole replay history per task.
    Collect(native::data::cli::CollectArgs),
    /// Inspect offline data files.
    #[command(subcommand)]
    Data(native::data::cli::DataCommand),
    /// Meta-train MACAW (or a baseline/ablation) on offline data, evaluate in MuJoCo, export.
    MetaTrain(native::train::MetaTrainArgs),
    /// Offline PEARL (the task-inference baseline) on the same offline data, evaluated with
    /// the same protocol.
    PearlTrain(native::pearl::train::PearlTrainArgs),
    /// Evaluate a model with the protocol (adapt on offline data, roll out), optionally
    /// recording rollouts for the demos.
    Eval(native::train::tools::EvalArgs),
    /// Export a run's last checkpoint as a model folder (model + one batch per test task).
    Export(native::train::tools::ExportArgs),
    /// The core's cross-check: meta-gradient and adapted parameters of a model on a batch file.
    Conformance(native::train::tools::ConformanceArgs),
    /// Online fine-tuning after offline adaptation (appendix D.4, Table 2).
    Finetune(native::train::tools::FinetuneArgs),
    /// Few-shot classification with MAML (appendix C.1): weight-transform vs plain layers.
    Fewshot(native::fewshot::FewShotArgs),
    /// The README's results table from the run summaries under `results/` (printed, checked
    /// or rewritten, with one learning-curve figure per family).
    Report {
        /// Folder of run summaries (`<name>/run.json`, `eval.json`, `eval.csv`, ...; written
        /// by scripts/save-run.py).
        #[arg(long, default_value = "results")]
        results: PathBuf,
        /// The file holding the generated table between its marker lines.
        #[arg(long, default_value = "README.md")]
        readme: PathBuf,
        /// Fail when the README's table differs from the generated one.
        #[arg(long, conflicts_with = "write")]
        check: bool,
        /// Rewrite the README's table and results/figures/<family>.png.
        #[arg(long)]
        write: bool,
    },
    /// Write the generated glyph set in Omniglot's folder layout (a substitute, not Omniglot).
    FewshotGenerate {
        /// Output folder (gets images_background/ and images_evaluation/).
        #[arg(long)]
        out: PathBuf,
        /// Write into images_background/ and images_evaluation/ even if they exist.
        #[arg(long)]
        force: bool,
        /// Characters (1,623 like Omniglot).
        #[arg(long, default_value_t = 1623)]
        characters: usize,
        /// Drawings per character.
        #[arg(long, default_value_t = 20)]
        drawings: usize,
        /// Seed of the generated glyphs.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
}

#[derive(Clone, Copy, ValueEnum)]
enum PolicyArg {
    /// Uniform in [-1, 1], seeded by --seed.
    Random,
    /// All zeros.
    Zero,
}

type AnyError = Box<dyn std::error::Error>;

fn main() -> ExitCode {
    let cli = Cli::parse();
    let models_dir = cli.models_dir.unwrap_or_else(mujoco::default_models_dir);
    let result = match cli.command {
        Command::EnvInfo { env, tasks, json } => env_info(&models_dir, env, tasks, json),
        Command::Rollout {
            env,
            task,
            out,
            force,
            seed,
            policy,
            steps,
        } => native::output::check_fresh([&out], force)
            .map_err(Into::into)
            .and_then(|()| rollout(&models_dir, env, task, &out, seed, policy, steps)),
        Command::Replay { file } => replay(&models_dir, &file),
        Command::BenchEnvs {
            seconds,
            threads,
            repeat,
            env,
            gym,
            json,
        } => bench_envs(&models_dir, seconds, threads, repeat, env, gym, json),
        Command::BenchAgents {
            obs,
            act,
            batch,
            updates,
            rounds,
            torch,
            json,
        } => bench_agents(obs, act, batch, updates, rounds, torch, json),
        Command::BenchMetaworld {
            envs,
            workers,
            steps,
            json,
        } => bench_metaworld(envs, workers, steps, json),
        Command::Collect(args) => {
            native::data::cli::collect_command(&models_dir, &args).map_err(Into::into)
        }
        Command::Data(cmd) => {
            native::data::cli::data_command(&models_dir, &cmd).map_err(Into::into)
        }
        Command::MetaTrain(args) => native::train::command(&models_dir, &args).map_err(Into::into),
        Command::PearlTrain(args) => {
            native::pearl::train::command(&models_dir, &args).map_err(Into::into)
        }
        Command::Eval(args) => {
            native::train::tools::eval_command(&models_dir, &args).map_err(Into::into)
        }
        Command::Export(args) => native::train::tools::export_command(&args).map_err(Into::into),
        Command::Conformance(args) => {
            native::train::tools::conformance_command(&args).map_err(Into::into)
        }
        Command::Finetune(args) => {
            native::train::tools::finetune_command(&models_dir, &args).map_err(Into::into)
        }
        Command::Report {
            results,
            readme,
            check,
            write,
        } => {
            let mode = match (check, write) {
                (true, _) => native::report::ReportMode::Check,
                (_, true) => native::report::ReportMode::Write,
                _ => native::report::ReportMode::Print,
            };
            native::report::report_command(&results, &readme, mode).map_err(Into::into)
        }
        Command::Fewshot(args) => native::fewshot::run(&args).map_err(Into::into),
        Command::FewshotGenerate {
            out,
            force,
            characters,
            drawings,
            seed,
        } => native::output::check_fresh(
            ["images_background", "images_evaluation"].map(|d| out.join(d)),
            force,
        )
        .map_err(Into::into)
        .and_then(|()| fewshot_generate(&out, characters, drawings, seed)),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let mut message = e.to_string();
            let mut source = e.source();
            while let Some(cause) = source {
                // An error whose message already ends with its cause's (thiserror's
                // "{path}: {source}") is not told the cause twice.
                let cause_text = cause.to_string();
                if !message.ends_with(&cause_text) {
                    message += &format!(": {cause_text}");
                }
                source = cause.source();
            }
            eprintln!("error: {message}");
            ExitCode::FAILURE
        }
    }
}

fn fewshot_generate(
    out: &Path,
    characters: usize,
    drawings: usize,
    seed: u64,
) -> Result<(), AnyError> {
    limits::count_usize("--characters", characters, 100_000)?;
    limits::count_usize("--drawings", drawings, 1_000)?;
    let set = macaw_core::fewshot::GlyphSet::generated_at(
        characters,
        drawings,
        seed,
        native::fewshot::OMNIGLOT_SIDE,
    );
    let background = characters * 964 / 1623;
    native::fewshot::write_omniglot_layout(&set, native::fewshot::OMNIGLOT_SIDE, out, background)
        .map_err(Into::into)
}

fn bench_agents(
    obs: usize,
    act: usize,
    batch: usize,
    updates: usize,
    rounds: usize,
    torch: bool,
    json: bool,
) -> Result<(), AnyError> {
    for (name, v, max) in [
        ("--obs", obs, 4096),
        ("--act", act, 4096),
        ("--batch", batch, 65_536),
        ("--updates", updates, 100_000),
        ("--rounds", rounds, 100),
    ] {
        if v == 0 || v > max {
            return Err(format!("{name} must be in 1..={max}, got {v}").into());
        }
    }
    use native::data::agent_bench::{bench_agents, TorchBench};
    let mut pytorch = torch.then(TorchBench::new).transpose()?;
    let mut rows = bench_agents(obs, act, batch, updates, rounds, || {
        if let Some(t) = pytorch.as_mut() {
            t.round(obs, act, batch, updates);
        }
    });
    if let Some(t) = pytorch {
        rows.extend(t.rows()?);
    }
    rows.sort_by(|a, b| a.algo.cmp(&b.algo).reverse());
    if json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
        return Ok(());
    }
    println!("| agent | engine | ms per update | updates/s | speed vs PyTorch |");
    println!("|---|---|---|---|---|");
    for r in &rows {
        let torch_ms = rows
            .iter()
            .find(|t| t.algo == r.algo && t.engine == "pytorch")
            .map(|t| t.ms_per_update);
        let ratio = torch_ms.map_or("-".to_string(), |t| format!("{:.2}x", t / r.ms_per_update));
        println!(
            "| {} | {} | {:.2} | {:.0} | {ratio} |",
            r.algo, r.engine, r.ms_per_update, r.updates_per_s
        );
    }
    Ok(())
}

fn bench_metaworld(envs: usize, workers: usize, steps: usize, json: bool) -> Result<(), AnyError> {
    let b = native::envs::metaworld::bench::bench(envs, workers, steps)?;
    if json {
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

fn env_info(dir: &Path, only: Option<EnvName>, tasks: bool, json: bool) -> Result<(), AnyError> {
    let names: Vec<EnvName> = only.map_or(EnvName::MUJOCO.to_vec(), |e| vec![e]);
    let mut out = Vec::new();
    for name in names {
        let env = envs::make(name, dir, 0)?;
        let split = env.split();
        let mut info = json!({
            "env": name.as_str(),
            "model_file": name.model_file(),
            "obs_dim": env.obs_dim(),
            "act_dim": env.act_dim(),
            "nq": env.nq(),
            "nv": env.nv(),
            "frame_skip": name.frame_skip(),
            "dt": env.dt(),
            "episode_len": envs::EPISODE_LEN,
            "num_tasks": env.num_tasks(),
            "train_tasks": split.train,
            "test_tasks": split.test,
        });
        if tasks {
            let params = (0..env.num_tasks())
                .map(|t| env.task_params_of(t))
                .collect::<Result<Vec<_>, _>>()?;
            info["task_params"] = serde_json::to_value(params)?;
        }
        out.push(info);
    }
    if json {
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    println!("MuJoCo {}", mujoco::linked_version());
    for e in &out {
        println!(
            "{:<16} obs {:>2}  act {}  nq {:>2}  nv {:>2}  frame skip {}  dt {}  episode {}  tasks {}",
            e["env"].as_str().unwrap_or(""),
            e["obs_dim"],
            e["act_dim"],
            e["nq"],
            e["nv"],
            e["frame_skip"],
            e["dt"],
            e["episode_len"],
            e["num_tasks"],
        );
        println!("{:<16} train {}", "", e["train_tasks"]);
        println!("{:<16} test  {}", "", e["test_tasks"]);
        if let Some(p) = e.get("task_params").and_then(|p| p.as_array()) {
            for (t, v) in p.iter().enumerate() {
                println!("{:<16} task {t}: {v}", "");
            }
        }
    }
    Ok(())
}

fn rollout(
    dir: &Path,
    name: EnvName,
    task: usize,
    out: &Path,
    seed: u64,
    policy: PolicyArg,
    steps: usize,
) -> Result<(), AnyError> {
    limits::count_usize("--steps", steps, limits::MAX_ROLLOUT_STEPS)?;
    let mut env = envs::make(name, dir, task)?;
    let policy = match policy {
        PolicyArg::Random => SimplePolicy::Random,
        PolicyArg::Zero => SimplePolicy::Zero,
    };
    let r = record::record_episode(env.as_mut(), seed, steps, policy)?;
    r.save(out)?;
    println!(
        "{} task {} seed {}: {} steps, return {:.3} -> {}",
        name,
        task,
        seed,
        r.steps,
        r.total_reward,
        out.display()
    );
    Ok(())
}

fn replay(dir: &Path, file: &Path) -> Result<(), AnyError> {
    let r = Rollout::load(file)?;
    let name: EnvName = r.env.parse()?;
    let mut env = envs::make(name, dir, r.task)?;
    let err = r.replay_error(env.as_mut())?;
    if !err.is_finite() {
        return Err(format!(
            "{}: replaying gave a non-finite deviation ({err}): the file's states are not reproducible",
            file.display()
        )
        .into());
    }
    println!(
        "{}: {} task {}, {} steps, largest deviation {:e}",
        file.display(),
        name,
        r.task,
        r.steps,
        err
    );
    Ok(())
}

fn bench_envs(
    dir: &Path,
    seconds: f64,
    threads: Option<usize>,
    repeat: usize,
    only: Option<EnvName>,
    gym: bool,
    json: bool,
) -> Result<(), AnyError> {
    limits::positive_finite("--seconds", seconds, limits::MAX_BENCH_SECONDS)?;
    limits::count_usize("--repeat", repeat, limits::MAX_BENCH_REPEAT)?;
    if let Some(t) = threads {
        limits::count_usize("--threads", t, limits::MAX_THREADS)?;
    }
    let names: Vec<EnvName> = only.map_or(bench::FAMILIES.to_vec(), |e| vec![e]);
    let mut rows: Vec<BenchRow> = Vec::new();
    for &name in &names {
        if !json {
            eprintln!("benchmarking {name} ...");
        }
        rows.push(bench::bench_family(name, dir, seconds, threads, repeat)?);
    }
    let gym_rows = if gym {
        Some(run_gym_bench(seconds, repeat)?)
    } else {
        None
    };
    let machine = json!({
        "cores": std::thread::available_parallelism().map_or(1, |n| n.get()),
        "mujoco": mujoco::linked_version(),
    });
    if json {
        let v = json!({ "machine": machine, "native": rows, "gymnasium": gym_rows });
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    println!(
        "environment steps per second (frame skip 5, random actions, best of {} x {} s, {} cores, MuJoCo {})",
        repeat,
        seconds,
        machine["cores"],
        mujoco::linked_version()
    );
    println!(
        "{:<14} {:>12} {:>12} {:>9} {:>16} {:>9}",
        "env", "bare physics", "single env", "x bare", "batched", "x single"
    );
    for r in &rows {
        println!(
            "{:<14} {:>12.0} {:>12.0} {:>9.2} {:>16} {:>9.2}",
            r.env,
            r.bare_physics,
            r.single_env,
            r.single_vs_bare,
            format!("{:.0} ({}x{})", r.batched, r.batch_envs, r.threads),
            r.batched_vs_single
        );
    }
    if let Some(g) = gym_rows {
        println!("gymnasium (Python, same machine):");
        for (k, v) in g.as_object().into_iter().flatten() {
            if !v.is_object() {
                continue;
            }
            println!(
                "{:<14} env {:>8.0}   bare mj_step {:>8.0}",
                k,
                v["env"].as_f64().unwrap_or(f64::NAN),
                v["bare"].as_f64().unwrap_or(f64::NAN)
            );
        }
    }
    Ok(())
}

/// Times gymnasium with the check venv's Python (native/tests/python/gym_bench.py).
fn run_gym_bench(seconds: f64, repeat: usize) -> Result<serde_json::Value, AnyError> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let python = root.join(".venv-check/bin/python");
    if !python.is_file() {
        return Err(format!(
            "{} not found: run scripts/setup-python-check.sh first (or leave out --gym)",
            python.display()
        )
        .into());
    }
    let script = root.join("native/tests/python/gym_bench.py");
    let out = std::process::Command::new(&python)
        .arg(&script)
        .arg("--seconds")
        .arg(seconds.to_string())
        .arg("--repeat")
        .arg(repeat.to_string())
        .output()?;
    if !out.status.success() {
        return Err(format!(
            "{} failed: {}",
            script.display(),
            String::from_utf8_lossy(&out.stderr)
        )
        .into());
    }
    Ok(serde_json::from_slice(&out.stdout)?)
}

#[cfg(test)]
mod tests {
    use super::Cli;
    use clap::CommandFactory;

    /// Every argument of every subcommand (help and version aside) has a help text, so
    /// `--help` explains each flag.
    #[test]
    fn every_argument_has_help() {
        fn walk(cmd: &clap::Command, path: &str, missing: &mut Vec<String>) {
            let path = format!("{path} {}", cmd.get_name());
            for arg in cmd.get_arguments() {
                let id = arg.get_id().as_str();
                if id == "help" || id == "version" || arg.is_hide_set() {
                    continue;
                }
                let text = arg.get_help().map(|h| h.to_string()).unwrap_or_default();
                if text.trim().is_empty() {
                    missing.push(format!("{path} --{id}"));
                }
            }
            for sub in cmd.get_subcommands() {
                walk(sub, &path, missing);
            }
        }
        let cmd = Cli::command();
        cmd.clone().debug_assert();
        let mut missing = Vec::new();
        walk(&cmd, "", &mut missing);
        assert!(missing.is_empty(), "arguments without help: {missing:#?}");
        // The walk reached the subcommands' own flags.
        let collect = cmd.find_subcommand("collect").expect("collect");
        assert!(collect.get_arguments().any(|a| a.get_id() == "env"));
    }

    /// `--env` lists the task families in the help of the commands that take one.
    #[test]
    fn env_flags_list_the_families() {
        let mut cmd = Cli::command();
        for sub in ["collect", "meta-train", "pearl-train", "rollout", "eval"] {
            let sub = cmd.find_subcommand_mut(sub).expect("subcommand");
            let help = sub.render_long_help().to_string();
            assert!(
                help.contains("cheetah-vel-ood") && help.contains("walker-params"),
                "{help}"
            );
        }
    }
}
