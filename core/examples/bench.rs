//! Benchmark of the standard configuration at Cheetah sizes (obs 20, act 6, batches of 256,
//! 5 tasks): second-order meta-step, first-order meta-step, adaptation (one value and one
//! policy step, then materialising the actor), acting on one observation.
//!
//! `cargo run --release -p macaw-core --example bench [-- --json FILE] [--reps N]
//! [--torch PYTHON | --no-torch]`
//!
//! With a Python that imports torch (`--torch PYTHON`, else `$MACAW_TORCH_PYTHON`, else the
//! workspace's `.venv-torch/bin/python` made by `scripts/setup-torch.sh`), the PyTorch
//! implementation in `bench/pytorch/` is measured in the same run: it runs as a server process
//! and every Rust repetition alternates with a PyTorch repetition of the same operation (the
//! order flips each time), so that the ratios compare the same phase of a noisy machine.
//! Without one, the PyTorch column shows the constants of the reference notes, labelled so.
//! PyTorch runs on the CPU in float32 with `torch.set_num_threads(2)` (`$MACAW_TORCH_THREADS`
//! changes that).
//! With `--features ndarray`, burn-ndarray is measured beside flex.

use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::time::Instant;

use burn::tensor::backend::Backend;
use macaw_core::batch::{sample_meta_batch, MetaBatch, TaskBatch, TaskBuffer};
use macaw_core::config::MetaGradient;
use macaw_core::meta::Engine;
use macaw_core::{Adapter, MacawConfig, MacawModel, MetaLearner};
use rand::SeedableRng;

#[path = "support/random_buffer.rs"]
mod support;
use support::{random_buffer, ACT, OBS};

/// The PyTorch figures of the reference notes (`performance.md`), used when torch is absent.
const REFERENCE_NOTES: [(&str, f64); 6] = [
    ("meta_step_second_order", 0.229),
    ("meta_step_first_order", 0.127),
    ("meta_step_second_order_reference", 0.229),
    ("meta_step_first_order_reference", 0.127),
    ("adaptation", 8.6e-3),
    ("act", 245e-6),
];

/// The PyTorch operation measured beside each Rust label (`bench/pytorch/bench_torch.py`).
fn torch_op(label: &str) -> &'static str {
    match label {
        "meta_step_second_order" | "meta_step_second_order_reference" => "meta_step_second_order",
        "meta_step_first_order" | "meta_step_first_order_reference" => "meta_step_first_order",
        "adaptation" => "adaptation",
        _ => "act",
    }
}

/// Calls of one PyTorch `act` repetition (a Python loop: its per-call cost is part of acting).
const TORCH_ACT_CALLS: usize = 200;

/// The PyTorch server (`bench_torch.py --serve`): one line `OP COUNT` in, seconds per call out.
struct Torch {
    child: Child,
    stdin: ChildStdin,
    stdout: BufReader<ChildStdout>,
    /// Versions, threads and dtype as the server reports them.
    info: serde_json::Value,
}

impl Torch {
    fn start(python: &Path) -> Result<Self, String> {
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench/pytorch/bench_torch.py");
        let mut child = Command::new(python)
            .arg(&script)
            .arg("--serve")
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .map_err(|e| format!("cannot start {}: {e}", python.display()))?;
        let stdin = child.stdin.take().expect("piped stdin");
        let mut stdout = BufReader::new(child.stdout.take().expect("piped stdout"));
        let mut line = String::new();
        stdout
            .read_line(&mut line)
            .map_err(|e| format!("reading from {}: {e}", script.display()))?;
        let Some(json) = line.trim().strip_prefix("ready ") else {
            let _ = child.kill();
            let _ = child.wait();
            return Err(format!(
                "{} {} did not start (said {:?}; is torch importable?)",
                python.display(),
                script.display(),
                line.trim()
            ));
        };
        let info = serde_json::from_str(json).map_err(|e| format!("server info: {e}"))?;
        Ok(Self {
            child,
            stdin,
            stdout,
            info,
        })
    }

    /// Seconds per call of `count` calls of `op`, measured inside the Python process.
    fn run(&mut self, op: &str, count: usize) -> Result<f64, String> {
        writeln!(self.stdin, "{op} {count}").map_err(|e| format!("torch server: {e}"))?;
        self.stdin
            .flush()
            .map_err(|e| format!("torch server: {e}"))?;
        let mut line = String::new();
        self.stdout
            .read_line(&mut line)
            .map_err(|e| format!("torch server: {e}"))?;
        line.trim()
            .parse()
            .map_err(|_| format!("torch server answered {:?} to {op}", line.trim()))
    }
}

impl Drop for Torch {
    fn drop(&mut self) {
        let _ = writeln!(self.stdin, "quit");
        let _ = self.stdin.flush();
        let _ = self.child.wait();
    }
}

/// Which Python runs the PyTorch side, if any.
fn torch_python(args: &[String]) -> Option<PathBuf> {
    if args.iter().any(|a| a == "--no-torch") {
        return None;
    }
    if let Some(i) = args.iter().position(|a| a == "--torch") {
        return Some(PathBuf::from(args.get(i + 1).expect("--torch PYTHON")));
    }
    if let Some(p) = std::env::var_os("MACAW_TORCH_PYTHON") {
        return Some(PathBuf::from(p));
    }
    let venv = Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv-torch/bin/python");
    venv.exists().then_some(venv)
}

fn buffers(n_tasks: usize) -> Vec<TaskBuffer> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    (0..n_tasks)
        .map(|_| random_buffer(&mut rng, 5, 200))
        .collect()
}

/// Median, min and max of a list of timings.
fn stats(mut t: Vec<f64>) -> [f64; 3] {
    t.sort_by(f64::total_cmp);
    [t[t.len() / 2], t[0], t[t.len() - 1]]
}

/// Timings of one label: Rust's, and PyTorch's with the median of the paired ratios.
struct Timed {
    rust: [f64; 3],
    torch: Option<([f64; 3], f64)>,
}

/// `reps` timings of `f` in seconds after one warm-up call, each divided by `per_call`. With a
/// torch server, each repetition is paired with one of `op` (`count` calls), the order of the
/// two flipping every repetition, after one warm-up of each. A server that fails is dropped.
fn time(
    reps: usize,
    per_call: usize,
    torch: &mut Option<Torch>,
    op: &str,
    count: usize,
    mut f: impl FnMut(),
) -> Timed {
    let mut rust_once = || {
        let s = Instant::now();
        f();
        s.elapsed().as_secs_f64() / per_call as f64
    };
    rust_once();
    let torch_once = |t: &mut Option<Torch>| -> Option<f64> {
        let r = t.as_mut()?.run(op, count);
        match r {
            Ok(s) => Some(s),
            Err(e) => {
                eprintln!("PyTorch side stopped: {e}");
                *t = None;
                None
            }
        }
    };
    torch_once(torch);
    let (mut rust, mut pt) = (Vec::with_capacity(reps), Vec::with_capacity(reps));
    for i in 0..reps {
        if i % 2 == 0 {
            rust.push(rust_once());
            pt.push(torch_once(torch));
        } else {
            pt.push(torch_once(torch));
            rust.push(rust_once());
        }
    }
    let torch = match pt.iter().copied().collect::<Option<Vec<f64>>>() {
        Some(pt) if torch.is_some() => {
            let ratios = pt.iter().zip(&rust).map(|(p, r)| p / r).collect();
            Some((stats(pt), stats(ratios)[0]))
        }
        _ => None,
    };
    Timed {
        rust: stats(rust),
        torch,
    }
}

fn bench<B: Backend>(name: &str, reps: usize, torch: &mut Option<Torch>) -> serde_json::Value {
    let device = B::Device::default();
    let bufs = buffers(5);
    let mut rng = rand::rngs::StdRng::seed_from_u64(2);
    let MetaBatch { inner, outer, .. } = sample_meta_batch(&bufs, 5, 256, 256, &mut rng).unwrap();
    let inner = TaskBatch::<B>::from_host(&inner, &device).unwrap();
    let outer = TaskBatch::<B>::from_host(&outer, &device).unwrap();
    let mut out = serde_json::Map::new();
    let mut pt = serde_json::Map::new();
    let mut ratios = serde_json::Map::new();
    let mut record = |label: &str, t: Timed| {
        out.insert(label.into(), serde_json::json!(t.rust));
        if let Some((p, paired)) = t.torch {
            pt.insert(label.into(), serde_json::json!(p));
            ratios.insert(
                label.into(),
                serde_json::json!({ "of_medians": p[0] / t.rust[0], "paired_median": paired }),
            );
        }
    };
    for (label, mg, engine) in [
        (
            "meta_step_second_order",
            MetaGradient::SecondOrder,
            Engine::Host,
        ),
        (
            "meta_step_first_order",
            MetaGradient::FirstOrder,
            Engine::Host,
        ),
        (
            "meta_step_second_order_reference",
            MetaGradient::SecondOrder,
            Engine::Tensor,
        ),
        (
            "meta_step_first_order_reference",
            MetaGradient::FirstOrder,
            Engine::Tensor,
        ),
    ] {
        let mut config = MacawConfig::default();
        config.outer.meta_gradient = mg;
        let model = MacawModel::<B>::init("bench", OBS, ACT, config.clone(), 0, &device).unwrap();
        let mut learner = MetaLearner::new(model.layout.clone(), config, model.params.clone())
            .unwrap()
            .with_engine(engine);
        let t = time(reps, 1, torch, torch_op(label), 1, || {
            learner.step(&inner, &outer).unwrap();
        });
        record(label, t);
    }
    let model =
        MacawModel::<B>::init("bench", OBS, ACT, MacawConfig::default(), 0, &device).unwrap();
    let one = bufs[0].gather(&bufs[0].uniform_indices(256, &mut rng));
    // Adaptation as the browser and evaluation run it: the model is loaded once (its initial
    // thetas computed then), each adaptation uploads the batch, adapts, materialises the actor.
    let adapter = Adapter::new(model.clone());
    let t = time(reps * 4, 1, torch, "adaptation", 1, || {
        std::hint::black_box(adapter.adapt(&one).unwrap());
    });
    record("adaptation", t);
    let mut actor = adapter.adapt(&one).unwrap();
    let obs = vec![0.1f32; OBS];
    let mut act = vec![0.0f32; ACT];
    let per_call = 1000;
    let t = time(reps * 4, per_call, torch, "act", TORCH_ACT_CALLS, || {
        for _ in 0..per_call {
            actor
                .act_into(std::hint::black_box(&obs), &mut act)
                .unwrap();
        }
    });
    record("act", t);
    let mut r = serde_json::json!({ "backend": name, "seconds_median_min_max": out });
    if !pt.is_empty() {
        r["pytorch_seconds_median_min_max"] = pt.into();
        r["ratio_pytorch_over_this"] = ratios.into();
    }
    r
}

/// The CPU's model name (`/proc/cpuinfo`), the cores this process may use and the load
/// average (`/proc/loadavg`), so that a saved run says on what and beside how much it ran.
fn machine(loadavg_start: &str) -> serde_json::Value {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|m| m.trim().to_string())
        })
        .unwrap_or_default();
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    serde_json::json!({
        "cpu": cpu,
        "cores": cores,
        "loadavg_start": loadavg_start,
        "loadavg_end": loadavg(),
    })
}

/// The 1, 5 and 15 minute load averages, as `/proc/loadavg` has them (empty if unreadable).
fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_default()
}

fn fmt(s: f64) -> String {
    if s < 1e-3 {
        format!("{:.1} us", s * 1e6)
    } else {
        format!("{:.2} ms", s * 1e3)
    }
}

fn main() {
    macaw_core::tune_allocator();
    let args: Vec<String> = std::env::args().collect();
    let arg = |flag: &str| {
        args.iter()
            .position(|a| a == flag)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    let reps: usize = arg("--reps").map_or(15, |r| r.parse().expect("--reps N"));
    let loadavg_start = loadavg();
    let mut torch = torch_python(&args).and_then(|py| match Torch::start(&py) {
        Ok(t) => Some(t),
        Err(e) => {
            eprintln!("PyTorch not measured: {e}");
            None
        }
    });
    let torch_info = torch.as_ref().map(|t| t.info.clone());
    #[allow(unused_mut)]
    let mut results = vec![bench::<burn_flex::Flex>("flex", reps, &mut torch)];
    #[cfg(feature = "ndarray")]
    results.push(bench::<burn_ndarray::NdArray<f32>>(
        "ndarray", reps, &mut torch,
    ));
    drop(torch);
    let date = std::process::Command::new("date")
        .args(["-u", "+%Y-%m-%dT%H:%M:%SZ"])
        .output()
        .ok()
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .map(|s| s.trim().to_string())
        .unwrap_or_default();
    match &torch_info {
        Some(i) => println!(
            "{date}  PyTorch {} measured in this run ({} threads, {}, {}), repetitions alternating with Rust's; \
             ratio = PyTorch / this, median of the paired ratios",
            i["torch"].as_str().unwrap_or("?"),
            i["threads"],
            i["dtype"].as_str().unwrap_or("?"),
            i["device"].as_str().unwrap_or("?"),
        ),
        None => println!(
            "{date}  PyTorch not measured (scripts/setup-torch.sh, or --torch PYTHON): its column holds \
             the reference notes' constants; ratio = note / this"
        ),
    }
    let machine = machine(&loadavg_start);
    println!(
        "machine: {}, {} cores; load average (1, 5, 15 min) {} at start, {} at end",
        machine["cpu"].as_str().unwrap_or("?"),
        machine["cores"],
        machine["loadavg_start"].as_str().unwrap_or("?"),
        machine["loadavg_end"].as_str().unwrap_or("?"),
    );
    let head = if torch_info.is_some() {
        "PyTorch now"
    } else {
        "PyTorch note"
    };
    println!(
        "  {:<34}{:>12}  {:<44}{:>8}",
        "", head, "this: median (min, max)", "ratio"
    );
    for r in &results {
        println!("backend: {}", r["backend"].as_str().unwrap());
        for (k, note) in REFERENCE_NOTES {
            let v = &r["seconds_median_min_max"][k];
            let [med, lo, hi] = [0, 1, 2].map(|i| v[i].as_f64().unwrap());
            let measured = r["pytorch_seconds_median_min_max"][k][0].as_f64();
            let (pt, ratio) = match measured {
                Some(p) => (
                    p,
                    r["ratio_pytorch_over_this"][k]["paired_median"]
                        .as_f64()
                        .unwrap(),
                ),
                None => (note, note / med),
            };
            let this = format!("median {} (min {}, max {})", fmt(med), fmt(lo), fmt(hi));
            println!("  {k:<34}{:>12}  {this:<44}{ratio:>7.1}x", fmt(pt));
        }
    }
    let notes: serde_json::Map<String, serde_json::Value> = REFERENCE_NOTES
        .iter()
        .map(|(k, v)| (k.to_string(), serde_json::json!(v)))
        .collect();
    let json = serde_json::json!({
        "machine": machine,
        "date": date,
        "pytorch": match &torch_info {
            Some(i) => serde_json::json!({ "source": "measured in this run, alternating with Rust", "info": i }),
            None => serde_json::json!({ "source": "reference notes (performance.md), not measured" }),
        },
        "pytorch_reference_seconds": notes,
        "results": results,
    });
    match arg("--json") {
        Some(path) => {
            std::fs::write(&path, serde_json::to_string_pretty(&json).unwrap()).expect("write JSON")
        }
        None => println!("{}", serde_json::to_string(&json).unwrap()),
    }
}
