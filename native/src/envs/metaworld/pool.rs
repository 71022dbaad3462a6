//! Meta-World environments stepped by Python worker processes.
//!
//! [`MetaWorld::start`] starts `workers` processes (`python -u -c worker.py`) and gives each
//! a contiguous share of the `envs` environment slots. Every call sends one request to every
//! worker first and then reads the answers, so the workers step their slots at the same
//! time, one process per core. All slots start and end their episodes together (Meta-World
//! episodes never end early; they are cut at [`EPISODE_LEN`] steps).
//!
//! A worker that dies gives [`MetaWorldError::WorkerDied`] with the end of its stderr: its
//! pipes close, so nothing waits for an answer that cannot come. A worker that stops
//! answering without dying (a hang in Python or MuJoCo) gives
//! [`MetaWorldError::WorkerTimeout`] after [`PoolConfig::timeout`] (default 120 s,
//! `$MACAW_METAWORLD_TIMEOUT`), and is killed: each worker's answers are read by a thread of
//! its own, and the pool waits for them with that limit.

use std::collections::VecDeque;
use std::io::{BufRead, BufReader, BufWriter};
use std::path::PathBuf;
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use super::protocol::{self, Op};
use super::{MetaWorldError, ACT_DIM, DEFAULT_TIMEOUT_S, EPISODE_LEN, OBS_DIM, TIMEOUT_VAR};
use crate::envs::TaskParams;

/// The worker's source, run with `python -u -c`.
pub const WORKER_SOURCE: &str = include_str!("worker.py");

/// Lines of a worker's stderr kept for error messages.
const STDERR_LINES: usize = 30;

/// How to start the workers.
#[derive(Clone, Debug)]
pub struct PoolConfig {
    /// A Python with `metaworld` (see [`super::default_python`]).
    pub python: PathBuf,
    /// Worker processes (at most one per slot).
    pub workers: usize,
    /// Environment slots in all.
    pub envs: usize,
    /// Seed of `metaworld.ML45(seed)`, which draws every class's 50 setups.
    pub benchmark_seed: u64,
    /// How long to wait for one answer of a worker before it counts as hung.
    pub timeout: Duration,
}

/// The answer timeout: `$MACAW_METAWORLD_TIMEOUT` seconds when that is a positive number,
/// otherwise [`DEFAULT_TIMEOUT_S`].
pub fn default_timeout() -> Duration {
    let s = std::env::var(TIMEOUT_VAR)
        .ok()
        .and_then(|v| v.trim().parse::<f64>().ok())
        .filter(|s| s.is_finite() && *s > 0.0)
        .unwrap_or(DEFAULT_TIMEOUT_S);
    Duration::from_secs_f64(s.min(1e9))
}

impl PoolConfig {
    /// `envs` slots over one worker per core (at most one per slot), ML45 seed 0.
    pub fn new(envs: usize) -> Self {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        PoolConfig {
            python: super::default_python(),
            workers: cores.min(envs).max(1),
            envs,
            benchmark_seed: 0,
            timeout: default_timeout(),
        }
    }
}

/// Where one episode starts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EpisodeStart {
    /// Task id: a train class `0..45` or a test class `45..50` (see [`super::split`]).
    pub task: usize,
    /// Which of the class's randomised setups (goal and object positions), `0..50`.
    pub setup: usize,
    /// Seed of the environment's reset.
    pub seed: u64,
}

/// Outputs of one step (or reset) of every slot, reused between calls.
#[derive(Clone, Debug, Default)]
pub struct MetaWorldStep {
    /// `obs[i * OBS_DIM..][..OBS_DIM]`: slot i's observation, as Python computed it.
    pub obs: Vec<f64>,
    /// Reward per slot (0 after a reset).
    pub rewards: Vec<f64>,
    /// Whether the task's success test holds after the step.
    pub success: Vec<bool>,
    /// The episodes reached [`EPISODE_LEN`] steps (all slots together).
    pub truncated: bool,
}

impl MetaWorldStep {
    /// Slot i's observation in f32, as the networks take it.
    pub fn obs_f32(&self, i: usize, out: &mut [f32]) {
        for (o, &v) in out.iter_mut().zip(&self.obs[i * OBS_DIM..][..OBS_DIM]) {
            *o = v as f32;
        }
    }
}

/// What a worker's reader thread passes on: one frame, the end of the stream, or a read
/// error.
type Frame = std::io::Result<Option<protocol::Response>>;

struct Worker {
    child: Child,
    stdin: BufWriter<ChildStdin>,
    /// Frames read from the worker's stdout by its reader thread.
    answers: Receiver<Frame>,
    stderr: Arc<Mutex<VecDeque<String>>>,
    slots: usize,
    timeout: Duration,
}

impl Worker {
    fn spawn(config: &PoolConfig, slots: usize) -> Result<Self, MetaWorldError> {
        let mut child = Command::new(&config.python)
            .arg("-u")
            .arg("-c")
            .arg(WORKER_SOURCE)
            .arg(config.benchmark_seed.to_string())
            .arg(slots.to_string())
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|source| MetaWorldError::Spawn {
                python: config.python.clone(),
                source,
            })?;
        let stderr = Arc::new(Mutex::new(VecDeque::new()));
        let err_pipe = child.stderr.take().expect("piped");
        let sink = stderr.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(err_pipe).lines() {
                let Ok(line) = line else { break };
                let mut tail = sink.lock().unwrap_or_else(|e| e.into_inner());
                if tail.len() == STDERR_LINES {
                    tail.pop_front();
                }
                tail.push_back(line);
            }
        });
        let mut stdout = BufReader::new(child.stdout.take().expect("piped"));
        let (tx, answers) = mpsc::channel::<Frame>();
        std::thread::spawn(move || loop {
            let frame = protocol::read_response(&mut stdout);
            let last = !matches!(frame, Ok(Some(_)));
            if tx.send(frame).is_err() || last {
                break;
            }
        });
        Ok(Worker {
            stdin: BufWriter::new(child.stdin.take().expect("piped")),
            answers,
            child,
            stderr,
            slots,
            timeout: config.timeout,
        })
    }

    /// The error for a worker that did not answer in time; the worker is killed (its reader
    /// thread then ends with its pipe).
    fn timed_out(&mut self, index: usize) -> MetaWorldError {
        let pid = self.child.id();
        let _ = self.child.kill();
        let _ = self.child.wait();
        // Let the stderr thread catch up with the last lines.
        std::thread::sleep(Duration::from_millis(50));
        let tail = self.stderr.lock().unwrap_or_else(|e| e.into_inner());
        MetaWorldError::WorkerTimeout {
            worker: index,
            pid,
            seconds: self.timeout.as_secs_f64(),
            stderr: tail.iter().cloned().collect::<Vec<_>>().join("\n"),
        }
    }

    /// The error for a worker whose pipes closed: its exit status and stderr.
    fn died(&mut self, index: usize) -> MetaWorldError {
        // The process may still be exiting; give it a moment to be reaped.
        let deadline = Instant::now() + Duration::from_secs(2);
        let status = loop {
            match self.child.try_wait() {
                Ok(Some(s)) => break s.to_string(),
                Ok(None) if Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(10))
                }
                Ok(None) => break "still running, but its pipes are closed".to_string(),
                Err(e) => break format!("status unknown: {e}"),
            }
        };
        // Let the stderr thread catch up with the last lines.
        std::thread::sleep(Duration::from_millis(50));
        let tail = self.stderr.lock().unwrap_or_else(|e| e.into_inner());
        MetaWorldError::WorkerDied {
            worker: index,
            status,
            stderr: tail.iter().cloned().collect::<Vec<_>>().join("\n"),
        }
    }

    fn send(&mut self, index: usize, op: Op, payload: &[u8]) -> Result<(), MetaWorldError> {
        protocol::write_request(&mut self.stdin, op, payload).map_err(|_| self.died(index))
    }

    fn receive(&mut self, index: usize) -> Result<Vec<u8>, MetaWorldError> {
        match self.answers.recv_timeout(self.timeout) {
            Ok(Ok(Some(Ok(payload)))) => Ok(payload),
            Ok(Ok(Some(Err(message)))) => Err(MetaWorldError::Worker {
                worker: index,
                message,
            }),
            Ok(Ok(None) | Err(_)) | Err(RecvTimeoutError::Disconnected) => Err(self.died(index)),
            Err(RecvTimeoutError::Timeout) => Err(self.timed_out(index)),
        }
    }
}

/// Meta-World ML45 on a pool of Python workers.
pub struct MetaWorld {
    workers: Vec<Worker>,
    class_names: Vec<String>,
    setups: usize,
    elapsed: usize,
    started: bool,
    broken: bool,
}

impl MetaWorld {
    /// Starts the workers and checks what they report against this crate's constants.
    pub fn start(config: &PoolConfig) -> Result<Self, MetaWorldError> {
        if config.envs == 0 || config.workers == 0 {
            return Err(MetaWorldError::Usage(format!(
                "a Meta-World pool needs at least one slot and one worker, got {} and {}",
                config.envs, config.workers
            )));
        }
        if !config.python.exists() {
            return Err(MetaWorldError::PythonMissing {
                path: config.python.clone(),
            });
        }
        let workers = config.workers.min(config.envs);
        let mut pool = Vec::with_capacity(workers);
        for w in 0..workers {
            let slots = config.envs / workers + usize::from(w < config.envs % workers);
            pool.push(Worker::spawn(config, slots)?);
        }
        for (i, w) in pool.iter_mut().enumerate() {
            w.send(i, Op::Hello, &[])?;
        }
        let mut hello = Vec::new();
        for (i, w) in pool.iter_mut().enumerate() {
            hello.push(w.receive(i)?);
        }
        let bad = |what: String| MetaWorldError::Protocol { worker: 0, what };
        let counts =
            protocol::u32s(&hello[0], 6).ok_or_else(|| bad("HELLO is too short".into()))?;
        let [version, obs, act, train, test, setups] = counts[..] else {
            unreachable!("six numbers")
        };
        if version != protocol::VERSION {
            return Err(bad(format!(
                "protocol version {version}, this build speaks {}",
                protocol::VERSION
            )));
        }
        if (obs, act, train, test) != (OBS_DIM as u32, ACT_DIM as u32, 45, 5) {
            return Err(bad(format!(
                "observations {obs}, actions {act}, {train} train and {test} test classes; \
                 ML45 has 39, 4, 45 and 5"
            )));
        }
        let class_names: Vec<String> = String::from_utf8_lossy(&hello[0][24..])
            .lines()
            .map(str::to_string)
            .collect();
        if class_names.len() != (train + test) as usize || hello.iter().any(|h| h != &hello[0]) {
            return Err(bad("the workers disagree about the class names".into()));
        }
        Ok(MetaWorld {
            workers: pool,
            class_names,
            setups: setups as usize,
            elapsed: 0,
            started: false,
            broken: false,
        })
    }

    /// Environment slots in all.
    pub fn num_envs(&self) -> usize {
        self.workers.iter().map(|w| w.slots).sum()
    }

    /// The class of each task id (`bin-picking-v3`, ...): train classes, then test classes.
    pub fn class_names(&self) -> &[String] {
        &self.class_names
    }

    /// Randomised setups per class.
    pub fn setups_per_class(&self) -> usize {
        self.setups
    }

    /// The setup of evaluation rollout `r`: the last setup first (49, 48, ...), since the
    /// collections use setup `e mod 50` for their episode `e` and start at 0.
    pub fn held_out_setup(&self, r: usize) -> usize {
        self.setups - 1 - r % self.setups
    }

    /// The parameters of a task id: its class.
    pub fn task_params(&self, task: usize) -> Result<TaskParams, MetaWorldError> {
        let name = self.class_names.get(task).ok_or_else(|| {
            MetaWorldError::Usage(format!(
                "Meta-World ML45 has tasks 0..{}, got {task}",
                self.class_names.len()
            ))
        })?;
        Ok(TaskParams::Class {
            index: task,
            name: name.clone(),
        })
    }

    /// Steps since the last reset.
    pub fn elapsed_steps(&self) -> usize {
        self.elapsed
    }

    /// Starts one episode per slot.
    pub fn reset(
        &mut self,
        starts: &[EpisodeStart],
        out: &mut MetaWorldStep,
    ) -> Result<(), MetaWorldError> {
        self.check_len("episode starts", starts.len(), 1)?;
        for s in starts {
            if s.task >= self.class_names.len() || s.setup >= self.setups {
                return Err(MetaWorldError::Usage(format!(
                    "Meta-World ML45 has tasks 0..{} with setups 0..{}, got task {} setup {}",
                    self.class_names.len(),
                    self.setups,
                    s.task,
                    s.setup
                )));
            }
        }
        let mut payloads = Vec::with_capacity(self.workers.len());
        let mut first = 0;
        for w in &self.workers {
            let mut payload = Vec::with_capacity(16 * w.slots);
            for s in &starts[first..first + w.slots] {
                protocol::put_reset(&mut payload, s.task as u32, s.setup as u32, s.seed);
            }
            payloads.push(payload);
            first += w.slots;
        }
        out.obs = self.exchange(Op::Reset, &payloads, OBS_DIM)?;
        let n = self.num_envs();
        out.rewards = vec![0.0; n];
        out.success = vec![false; n];
        out.truncated = false;
        self.elapsed = 0;
        self.started = true;
        Ok(())
    }

    /// One step of every slot; `actions[i * ACT_DIM..][..ACT_DIM]` is slot i's (clipped to
    /// [-1, 1] by Meta-World).
    pub fn step(&mut self, actions: &[f32], out: &mut MetaWorldStep) -> Result<(), MetaWorldError> {
        self.check_len("actions", actions.len(), ACT_DIM)?;
        if let Some((i, a)) = actions.iter().enumerate().find(|(_, a)| !a.is_finite()) {
            return Err(MetaWorldError::Usage(format!(
                "action entry {i} is {a}; actions must be finite numbers"
            )));
        }
        if !self.started || self.elapsed >= EPISODE_LEN {
            return Err(MetaWorldError::Usage(format!(
                "the episodes have {} of {EPISODE_LEN} steps: reset before stepping",
                self.elapsed
            )));
        }
        let mut payloads = Vec::with_capacity(self.workers.len());
        let mut first = 0;
        for w in &self.workers {
            let n = w.slots * ACT_DIM;
            let mut payload = Vec::with_capacity(4 * n);
            protocol::put_f32s(&mut payload, &actions[first..first + n]);
            payloads.push(payload);
            first += n;
        }
        let values = self.exchange(Op::Step, &payloads, OBS_DIM + 2)?;
        out.obs.clear();
        out.rewards.clear();
        out.success.clear();
        for row in values.chunks_exact(OBS_DIM + 2) {
            out.obs.extend_from_slice(&row[..OBS_DIM]);
            out.rewards.push(row[OBS_DIM]);
            out.success.push(row[OBS_DIM + 1] > 0.5);
        }
        self.elapsed += 1;
        out.truncated = self.elapsed >= EPISODE_LEN;
        Ok(())
    }

    /// The scripted expert's action for each slot's current state (not clipped); the expert
    /// sees the goal, which the observations hide.
    pub fn expert_actions(&mut self, out: &mut Vec<f32>) -> Result<(), MetaWorldError> {
        if !self.started {
            return Err(MetaWorldError::Usage(
                "the expert needs an observation: reset first".into(),
            ));
        }
        let values = self.exchange(Op::Expert, &[], ACT_DIM)?;
        out.clear();
        out.extend(values.iter().map(|&v| v as f32));
        Ok(())
    }

    /// Sends f32 numbers to worker 0 and returns what it decoded, as f64 (codec check).
    pub fn echo(&mut self, values: &[f32]) -> Result<Vec<f64>, MetaWorldError> {
        self.check_usable()?;
        let mut payload = Vec::with_capacity(4 * values.len());
        protocol::put_f32s(&mut payload, values);
        let answer = self.workers[0]
            .send(0, Op::Echo, &payload)
            .and_then(|()| self.workers[0].receive(0))
            .and_then(|p| decode_f64s(0, &p, values.len()));
        if matches!(
            answer,
            Err(MetaWorldError::WorkerDied { .. }
                | MetaWorldError::WorkerTimeout { .. }
                | MetaWorldError::Protocol { .. })
        ) {
            self.broken = true;
        }
        answer
    }

    /// The process ids of the workers (to watch or stop them).
    pub fn worker_pids(&self) -> Vec<u32> {
        self.workers.iter().map(|w| w.child.id()).collect()
    }

    /// Stops the workers and waits for them.
    pub fn close(mut self) -> Result<(), MetaWorldError> {
        for i in 0..self.workers.len() {
            self.workers[i].send(i, Op::Close, &[])?;
        }
        for i in 0..self.workers.len() {
            self.workers[i].receive(i)?;
        }
        Ok(())
    }

    fn check_len(&self, what: &str, got: usize, per_slot: usize) -> Result<(), MetaWorldError> {
        let want = self.num_envs() * per_slot;
        if got != want {
            return Err(MetaWorldError::Usage(format!(
                "{what}: got {got} numbers, {} slots need {want}",
                self.num_envs()
            )));
        }
        Ok(())
    }

    fn check_usable(&self) -> Result<(), MetaWorldError> {
        if self.broken {
            return Err(MetaWorldError::Usage(
                "this Meta-World pool stopped after an earlier error (a worker died or \
                 answered out of protocol): start a new one"
                    .into(),
            ));
        }
        Ok(())
    }

    /// Sends `op` with `payloads[i]` (none: empty) to every worker i first, then reads every
    /// answer: `per_slot` f64 numbers per slot, concatenated in slot order. Every worker's
    /// answer is read even after an error, so the workers stay in step with the pool; a dead
    /// worker or a malformed answer breaks the pool, and later calls are refused.
    fn exchange(
        &mut self,
        op: Op,
        payloads: &[Vec<u8>],
        per_slot: usize,
    ) -> Result<Vec<f64>, MetaWorldError> {
        self.check_usable()?;
        let mut error = None;
        let mut sent = vec![false; self.workers.len()];
        for (i, w) in self.workers.iter_mut().enumerate() {
            let payload = payloads.get(i).map_or(&[][..], Vec::as_slice);
            match w.send(i, op, payload) {
                Ok(()) => sent[i] = true,
                Err(e) => {
                    error.get_or_insert(e);
                }
            }
        }
        let mut values = Vec::with_capacity(self.num_envs() * per_slot);
        for (i, w) in self.workers.iter_mut().enumerate() {
            if !sent[i] {
                continue;
            }
            let n = w.slots * per_slot;
            match w.receive(i).and_then(|p| decode_f64s(i, &p, n)) {
                Ok(v) => values.extend_from_slice(&v),
                Err(e) => {
                    error.get_or_insert(e);
                }
            }
        }
        match error {
            None => Ok(values),
            Some(e) => {
                if !matches!(e, MetaWorldError::Worker { .. }) {
                    self.broken = true;
                }
                Err(e)
            }
        }
    }
}

/// `n` f64 numbers from worker `i`'s answer.
fn decode_f64s(i: usize, payload: &[u8], n: usize) -> Result<Vec<f64>, MetaWorldError> {
    match protocol::f64s(payload) {
        Some(v) if v.len() == n => Ok(v),
        _ => Err(MetaWorldError::Protocol {
            worker: i,
            what: format!("expected {n} f64 numbers, got {} bytes", payload.len()),
        }),
    }
}

impl Drop for Worker {
    /// A worker left behind by an error (a pool that failed to start) is stopped; the pool's
    /// own drop has closed the others gracefully before.
    fn drop(&mut self) {
        if matches!(self.child.try_wait(), Ok(None)) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

impl Drop for MetaWorld {
    fn drop(&mut self) {
        for w in &mut self.workers {
            // Closing stdin ends the worker's loop; a worker that does not exit soon is killed.
            let _ = protocol::write_request(&mut w.stdin, Op::Close, &[]);
            let deadline = Instant::now() + Duration::from_secs(2);
            while matches!(w.child.try_wait(), Ok(None)) && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(5));
            }
            let _ = w.child.kill();
            let _ = w.child.wait();
        }
    }
}

#[cfg(all(test, unix))]
mod tests {
    use super::*;

    /// A stand-in "Python" that writes a line to stderr and then never answers.
    fn silent_worker(dir: &std::path::Path) -> PathBuf {
        use std::os::unix::fs::PermissionsExt;
        let path = dir.join("silent-python.sh");
        std::fs::write(
            &path,
            "#!/bin/sh\necho 'loading the benchmark...' >&2\nexec sleep 600\n",
        )
        .unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755)).unwrap();
        path
    }

    #[test]
    fn a_worker_that_never_answers_times_out_with_its_stderr() {
        let dir = std::env::temp_dir().join(format!("macaw-pool-timeout-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut config = PoolConfig::new(2);
        config.workers = 2;
        config.python = silent_worker(&dir);
        config.timeout = Duration::from_millis(1500);
        let err = MetaWorld::start(&config).err().expect("no answer, no pool");
        let text = err.to_string();
        assert!(
            matches!(err, MetaWorldError::WorkerTimeout { worker: 0, .. }),
            "{text}"
        );
        assert!(
            text.contains("worker 0") && text.contains("1.5 s"),
            "{text}"
        );
        assert!(text.contains("loading the benchmark"), "{text}");
        assert!(text.contains(TIMEOUT_VAR), "{text}");
        if let MetaWorldError::WorkerTimeout { pid, .. } = err {
            let deadline = Instant::now() + Duration::from_secs(10);
            while std::path::Path::new(&format!("/proc/{pid}")).exists()
                && Instant::now() < deadline
            {
                std::thread::sleep(Duration::from_millis(20));
            }
            assert!(
                !std::path::Path::new(&format!("/proc/{pid}")).exists(),
                "the hung worker {pid} was stopped"
            );
        }
        std::fs::remove_dir_all(&dir).ok();
    }
}
