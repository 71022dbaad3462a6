//! Data-parallel meta-training (`--peers`, `--nodes`, feature `collective`): two local peers
//! and two processes on 127.0.0.1 against one process, a peer that fails, a node that is
//! killed, and nodes that disagree.
#![cfg(feature = "collective")]

mod support;

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use macaw_core::meta::Engine;
use macaw_core::{checkpoint, Cpu};
use native::envs::EnvName;
use native::mujoco::default_models_dir;
use native::train::{self, ScaleOut, TrainBackend, TrainConfig};
use support::tiny_run::{make_data, tiny_config, tmp};

/// burn-collective's state is per process: one data-parallel run at a time here.
static SERIAL: Mutex<()> = Mutex::new(());

/// The largest difference of two parameter sets relative to the larger magnitude (at least
/// 1e-3 of scale, so that near-zero entries do not dominate).
fn max_rel(a: &[Vec<f32>], b: &[Vec<f32>]) -> f64 {
    a.iter()
        .zip(b)
        .flat_map(|(x, y)| x.iter().zip(y))
        .map(|(&x, &y)| {
            let (x, y) = (f64::from(x), f64::from(y));
            (x - y).abs() / x.abs().max(y.abs()).max(1e-3)
        })
        .fold(0.0, f64::max)
}

/// Tiny data of five tasks, four for training, and a run with 4 tasks per meta-step.
fn setup(name: &str, steps: u64) -> (PathBuf, TrainConfig) {
    let data = tmp(&format!("{name}-data"));
    make_data(&data, EnvName::CheetahVel, &[0, 1, 2, 3, 4]);
    let mut cfg = tiny_config(data.clone(), steps);
    cfg.train_tasks = vec![0, 1, 3, 4];
    cfg.macaw.outer.tasks_per_step = 4;
    (data, cfg)
}

/// Parameters of the one-process run on the tensor engine.
fn single(cfg: &TrainConfig, name: &str) -> Vec<Vec<f32>> {
    let dir = tmp(name);
    let out = train::run_on::<Cpu>(
        cfg,
        &dir,
        &default_models_dir(),
        false,
        true,
        Engine::Tensor,
    )
    .unwrap();
    out.model.params.to_host()
}

/// A run of `peers` local peers in this process, in a fresh folder `name`.
fn with_peers(cfg: &TrainConfig, name: &str, peers: usize) -> anyhow::Result<train::RunOutcome> {
    let scale = ScaleOut {
        peers,
        ..ScaleOut::default()
    };
    let (models, dir) = (default_models_dir(), tmp(name));
    train::run_scaled(
        cfg,
        &dir,
        &models,
        false,
        true,
        TrainBackend::Cpu,
        Engine::Host,
        &scale,
    )
}

/// Two local peers give the one-process parameters up to the summation order, and the same
/// seed gives the same parameters twice (two peers sum exactly).
#[test]
fn two_local_peers_match_one_process() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (_, cfg) = setup("local", 4);
    let one = single(&cfg, "local-one");
    let run = |name: &str| {
        let out = with_peers(&cfg, name, 2).unwrap();
        assert_eq!(
            out.evals.last().map(|e| e.step),
            Some(4),
            "node 0 evaluates"
        );
        out.model.params.to_host()
    };
    let two = run("local-two");
    let start = train::initial_model(&cfg).unwrap().params.to_host();
    assert!(
        max_rel(&one, &start) > 1e-3,
        "four meta-steps moved the parameters"
    );
    let r = max_rel(&two, &one);
    assert!(r <= 1e-4, "two peers and one process differ by {r:e}");
    assert_eq!(two, run("local-two-again"), "two peers repeat bit for bit");
}

/// More peers than tasks per meta-step, and peers for the multi-task baseline, are refused.
#[test]
fn impossible_splits_are_refused() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (_, cfg) = setup("refused", 2);
    let err = with_peers(&cfg, "refused-a", 5).unwrap_err();
    assert!(
        format!("{err:#}").contains("every peer needs at least one task"),
        "{err:#}"
    );
    let mut cfg = TrainConfig::new(
        EnvName::CheetahVel,
        train::Preset::Smoke,
        train::Variant::MtFt,
        cfg.data_dir.clone(),
        0,
    )
    .with_tasks(vec![0, 1, 3, 4], vec![2]);
    cfg.macaw.outer.tasks_per_step = 4;
    cfg.steps = 2;
    let err = with_peers(&cfg, "refused-b", 2).unwrap_err();
    assert!(
        format!("{err:#}").contains("not the multi-task baseline"),
        "{err:#}"
    );
}

fn native() -> Command {
    Command::new(env!("CARGO_BIN_EXE_native"))
}

/// A free TCP port on 127.0.0.1 (free when asked; the test binds it soon after).
fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn write_config(cfg: &TrainConfig, dir: &Path) -> PathBuf {
    let path = dir.join("train-config.json");
    std::fs::write(&path, serde_json::to_vec_pretty(cfg).unwrap()).unwrap();
    path
}

/// `native meta-train` as node `node` of two, with its output captured.
fn node(config: &Path, run: &Path, node: u32, ports: (u16, u16), timeout: u64) -> Child {
    native()
        .args(["meta-train", "--no-collect", "--nodes", "2"])
        .arg("--config")
        .arg(config)
        .arg("--run")
        .arg(run)
        .args(["--node", &node.to_string()])
        .args(["--coordinator", &format!("127.0.0.1:{}", ports.0)])
        .args(["--node-address", &format!("127.0.0.1:{}", ports.1)])
        .args(["--peer-timeout", &timeout.to_string()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Nodes 0 and 1 of two on 127.0.0.1, node `k` with `configs[k]` and `runs[k]`, on fresh
/// ports.
fn two_nodes(configs: [&Path; 2], runs: [&Path; 2], timeout: u64) -> [Child; 2] {
    let coordinator = free_port();
    [0, 1].map(|k| {
        node(
            configs[k],
            runs[k],
            k as u32,
            (coordinator, free_port()),
            timeout,
        )
    })
}

/// Waits for `child` at most `limit`; kills it and fails past that.
fn wait(mut child: Child, limit: Duration, what: &str) -> Output {
    let t0 = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if t0.elapsed() > limit {
            let _ = child.kill();
            let out = child.wait_with_output().unwrap();
            panic!(
                "{what} still running after {limit:?}: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    child.wait_with_output().unwrap()
}

fn checkpoint_params(run: &Path) -> (u64, Vec<Vec<f32>>) {
    let bytes = std::fs::read(run.join("checkpoint.safetensors")).unwrap();
    let (_, learner) = checkpoint::from_bytes::<Cpu>(&bytes, &Default::default()).unwrap();
    (learner.optimizer.step, learner.host_params().to_vec())
}

/// Two processes on 127.0.0.1, each one peer, give the one-process parameters; node 1
/// writes nothing.
#[test]
fn two_processes_match_one_process() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (data, cfg) = setup("nodes", 4);
    let one = single(&cfg, "nodes-one");
    let config = write_config(&cfg, &data);
    let (run0, run1) = (tmp("nodes-run0"), tmp("nodes-run1"));
    std::fs::remove_dir_all(&run0).unwrap();
    std::fs::remove_dir_all(&run1).unwrap();
    let [a, b] = two_nodes([&config, &config], [&run0, &run1], 120);
    let (a, b) = (
        wait(a, Duration::from_secs(300), "node 0"),
        wait(b, Duration::from_secs(300), "node 1"),
    );
    for (out, name) in [(&a, "node 0"), (&b, "node 1")] {
        assert!(
            out.status.success(),
            "{name}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    assert!(!run1.exists(), "node 1 wrote no run folder");
    let (step, two) = checkpoint_params(&run0);
    assert_eq!(step, 4);
    let r = max_rel(&two, &one);
    assert!(r <= 1e-4, "two processes and one differ by {r:e}");
    assert!(
        run0.join("export").join("model.safetensors").is_file(),
        "node 0 exported"
    );
}

/// A local peer that fails stops the run by name, with the last checkpoint intact; the run
/// resumed from it ends with the uninterrupted run's parameters and logs.
#[test]
fn a_failing_peer_stops_the_run_by_name_and_it_resumes() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (data, cfg) = setup("fail", 6);
    let config = write_config(&cfg, &data);
    let two_peers = |run: &Path, resume: bool, fail: Option<&str>| {
        let mut c = native();
        c.args(["meta-train", "--no-collect", "--peers", "2"])
            .arg("--config")
            .arg(&config)
            .arg("--run")
            .arg(run);
        if resume {
            c.arg("--resume");
        }
        if let Some(f) = fail {
            c.env("MACAW_TEST_PEER_FAILS", f);
        }
        c.output().unwrap()
    };
    let run = tmp("fail-run");
    std::fs::remove_dir_all(&run).unwrap();
    let out = two_peers(&run, false, Some("1:3"));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("peer 1 (node 0) failed"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(
        checkpoint_params(&run).0,
        2,
        "the checkpoint of step 2 is kept"
    );

    let out = two_peers(&run, true, None);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let whole = tmp("fail-whole");
    std::fs::remove_dir_all(&whole).unwrap();
    let out = two_peers(&whole, false, None);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        checkpoint_params(&run),
        checkpoint_params(&whole),
        "resumed == uninterrupted"
    );
    let losses = |dir: &Path| -> Vec<String> {
        let text = std::fs::read_to_string(dir.join("steps.csv")).unwrap();
        // Every column but the last, wall-clock seconds.
        text.lines()
            .map(|l| l.rsplit_once(',').map_or(l, |(a, _)| a).to_string())
            .collect()
    };
    assert_eq!(losses(&run), losses(&whole));
    assert_eq!(
        std::fs::read(run.join("eval.csv")).unwrap(),
        std::fs::read(whole.join("eval.csv")).unwrap()
    );
}

/// A node killed mid-run stops the other (when the connection drops, or at its timeout),
/// with the last checkpoint intact.
#[test]
fn a_killed_node_stops_the_run() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (data, mut cfg) = setup("kill", 100_000);
    cfg.eval_every = 100_000;
    let config = write_config(&cfg, &data);
    let (run0, run1) = (tmp("kill-run0"), tmp("kill-run1"));
    std::fs::remove_dir_all(&run0).unwrap();
    let [a, mut b] = two_nodes([&config, &config], [&run0, &run1], 10);
    let t0 = Instant::now();
    while !run0.join("checkpoint.safetensors").exists() {
        assert!(t0.elapsed() < Duration::from_secs(240), "no checkpoint");
        std::thread::sleep(Duration::from_millis(50));
    }
    b.kill().unwrap();
    let _ = b.wait();
    let out = wait(
        a,
        Duration::from_secs(120),
        "node 0 after node 1 was killed",
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    // Node 0 either sees the connection drop or waits out its timeout.
    assert!(
        err.contains("broke off") || err.contains("no answer from the other peers within 10 s"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
    let (step, _) = checkpoint_params(&run0);
    assert!(
        step >= 2 && step % 2 == 0,
        "a checkpoint of an even step is intact: {step}"
    );
}

/// Nodes whose configurations differ refuse to start together.
#[test]
fn disagreeing_nodes_are_refused() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (data, cfg) = setup("disagree", 4);
    let config0 = write_config(&cfg, &data);
    let mut other = cfg.clone();
    other.seed += 1;
    let dir1 = tmp("disagree-cfg");
    let config1 = write_config(&other, &dir1);
    let (run0, run1) = (tmp("disagree-run0"), tmp("disagree-run1"));
    std::fs::remove_dir_all(&run0).unwrap();
    let [a, b] = two_nodes([&config0, &config1], [&run0, &run1], 60);
    for (child, name) in [(a, "node 0"), (b, "node 1")] {
        let out = wait(child, Duration::from_secs(180), name);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{name}: {err}");
        assert!(
            err.contains("do not start from the same run"),
            "{name}: {err}"
        );
    }
}
