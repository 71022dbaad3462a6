//! Many environments stepped at once (typically one per task), spread over a fixed set of
//! threads (default: one per core): the batch that `bench-envs` times. (The offline
//! transitions of training are `macaw_core::batch`, a different thing.)
//!
//! Actions and outputs are flat row-major arrays: `actions[i * act_dim..][..act_dim]` is
//! environment i's action, `obs[i * obs_dim..][..obs_dim]` its observation. Environments
//! are independent, so the results equal stepping them one by one (tested).
//!
//! The environments are split into contiguous chunks, one per thread: the calling thread
//! steps chunk 0 and persistent worker threads step the others, always the same chunk, so
//! each environment's data stays in one core's cache. Workers wait for the next step by
//! spinning for up to [`SPIN`] before they sleep: on this kind of virtual machine waking a
//! sleeping thread costs tens of microseconds, as much as a whole HalfCheetah step, and a
//! thread pool that sleeps between steps (rayon) measured 20-40 % slower.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::envs::{check_action, Env, EnvError, MujocoEnv};

/// How long a worker (and the caller, waiting for the workers) spins before it sleeps.
pub const SPIN: Duration = Duration::from_millis(2);

/// Outputs of one batched step (or reset), reused between steps.
#[derive(Clone, Debug, Default)]
pub struct BatchStep {
    /// `[n, obs_dim]`: each environment's observation after the step or reset.
    pub obs: Vec<f32>,
    /// `[n]`: each environment's reward (0 after a reset).
    pub rewards: Vec<f64>,
    /// `[n]`: whether the family's termination rule fired (false after a reset).
    pub terminated: Vec<bool>,
    /// `[n]`: whether the episode reached `EPISODE_LEN` steps (false after a reset).
    pub truncated: Vec<bool>,
}

impl BatchStep {
    fn resize(&mut self, n: usize, obs_dim: usize) {
        self.obs.resize(n * obs_dim, 0.0);
        self.rewards.resize(n, 0.0);
        self.terminated.resize(n, false);
        self.truncated.resize(n, false);
    }
}

type Chunk = Arc<Mutex<Vec<Box<dyn Env>>>>;

#[derive(Clone, Copy, PartialEq, Eq)]
enum Command {
    Step,
    Reset,
}

/// A worker's input and output for one command.
struct Job {
    command: Command,
    actions: Vec<f32>,
    seeds: Vec<u64>,
    out: BatchStep,
    result: Result<(), EnvError>,
}

struct Shared {
    /// Bumped by the caller to start a command.
    epoch: AtomicU64,
    /// Set to the epoch by the worker when the command is done.
    done: AtomicU64,
    stop: AtomicBool,
    job: Mutex<Job>,
}

struct Worker {
    shared: Arc<Shared>,
    chunk: Chunk,
    thread: Option<JoinHandle<()>>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panic inside an environment is turned into an error by the worker, so a poisoned
    // lock only means that error was already reported; the data is still usable.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// Runs a command on a chunk, writing into `out` (already sized for the chunk).
fn run(
    envs: &mut [Box<dyn Env>],
    command: Command,
    actions: &[f32],
    seeds: &[u64],
    out: &mut BatchStep,
    act_dim: usize,
    obs_dim: usize,
) -> Result<(), EnvError> {
    for (i, env) in envs.iter_mut().enumerate() {
        let o = &mut out.obs[i * obs_dim..(i + 1) * obs_dim];
        match command {
            Command::Reset => {
                o.copy_from_slice(env.reset(seeds[i]));
                out.rewards[i] = 0.0;
                out.terminated[i] = false;
                out.truncated[i] = false;
            }
            Command::Step => {
                let s = env.step(&actions[i * act_dim..(i + 1) * act_dim])?;
                o.copy_from_slice(s.obs);
                out.rewards[i] = s.reward;
                out.terminated[i] = s.terminated;
                out.truncated[i] = s.truncated;
            }
        }
    }
    Ok(())
}

fn worker_loop(shared: Arc<Shared>, chunk: Chunk, act_dim: usize, obs_dim: usize) {
    let mut seen = 0u64;
    loop {
        // Wait for the next command: spin, then sleep until unparked.
        let start = Instant::now();
        let mut spins = 0u32;
        loop {
            if shared.stop.load(Ordering::Acquire) {
                return;
            }
            let e = shared.epoch.load(Ordering::Acquire);
            if e != seen {
                seen = e;
                break;
            }
            spins = spins.wrapping_add(1);
            if !spins.is_multiple_of(256) || start.elapsed() < SPIN {
                std::hint::spin_loop();
            } else {
                std::thread::park_timeout(Duration::from_millis(50));
            }
        }
        {
            let mut job = lock(&shared.job);
            let mut envs = lock(&chunk);
            let Job {
                command,
                actions,
                seeds,
                out,
                result,
            } = &mut *job;
            *result = catch_unwind(AssertUnwindSafe(|| {
                run(&mut envs, *command, actions, seeds, out, act_dim, obs_dim)
            }))
            .unwrap_or_else(|_| Err(EnvError::Batch("an environment panicked".into())));
        }
        shared.done.store(seen, Ordering::Release);
    }
}

/// Environments of one family stepped together on a fixed set of threads (see the module docs).
pub struct BatchEnv {
    /// Chunk 0, stepped by the calling thread.
    own: Vec<Box<dyn Env>>,
    workers: Vec<Worker>,
    /// Start index of each chunk (own first, then the workers'), plus the total at the end.
    starts: Vec<usize>,
    name: MujocoEnv,
    epoch: u64,
}

impl BatchEnv {
    /// `threads = None`: one thread per available core. Never more threads than
    /// environments.
    pub fn new(envs: Vec<Box<dyn Env>>, threads: Option<usize>) -> Result<Self, EnvError> {
        let name = match envs.first() {
            Some(e) => e.name(),
            None => {
                return Err(EnvError::Batch(
                    "a batch needs at least one environment".into(),
                ))
            }
        };
        if let Some(other) = envs.iter().find(|e| e.name() != name) {
            return Err(EnvError::Batch(format!(
                "a batch holds one family; got {name} and {}",
                other.name()
            )));
        }
        let n = envs.len();
        let threads = threads
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
            .clamp(1, n);
        // Chunk sizes differ by at most one.
        let mut starts = vec![0];
        for t in 0..threads {
            let size = n / threads + usize::from(t < n % threads);
            starts.push(starts[t] + size);
        }
        let mut rest = envs;
        let mut chunks = Vec::with_capacity(threads);
        for t in (0..threads).rev() {
            chunks.push(rest.split_off(starts[t]));
        }
        chunks.reverse();
        let mut chunks = chunks.into_iter();
        let own = chunks.next().expect("at least one chunk");
        let (act_dim, obs_dim) = (name.act_dim(), name.obs_dim());
        let mut workers = Vec::new();
        for (k, envs) in chunks.enumerate() {
            let len = envs.len();
            let shared = Arc::new(Shared {
                epoch: AtomicU64::new(0),
                done: AtomicU64::new(0),
                stop: AtomicBool::new(false),
                job: Mutex::new(Job {
                    command: Command::Step,
                    actions: vec![0.0; len * act_dim],
                    seeds: vec![0; len],
                    out: {
                        let mut o = BatchStep::default();
                        o.resize(len, obs_dim);
                        o
                    },
                    result: Ok(()),
                }),
            });
            let chunk: Chunk = Arc::new(Mutex::new(envs));
            let thread = std::thread::Builder::new()
                .name(format!("macaw-env-{}", k + 1))
                .spawn({
                    let (shared, chunk) = (shared.clone(), chunk.clone());
                    move || worker_loop(shared, chunk, act_dim, obs_dim)
                })
                .map_err(|e| EnvError::Batch(format!("could not start a worker thread: {e}")))?;
            workers.push(Worker {
                shared,
                chunk,
                thread: Some(thread),
            });
        }
        Ok(Self {
            own,
            workers,
            starts,
            name,
            epoch: 0,
        })
    }

    /// Number of environments.
    pub fn len(&self) -> usize {
        *self.starts.last().expect("starts is never empty")
    }
    /// Whether there are no environments (never true: [`BatchEnv::new`] refuses an empty batch).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// The environment family of every member.
    pub fn name(&self) -> MujocoEnv {
        self.name
    }
    /// Threads that step environments, the calling one included.
    pub fn threads(&self) -> usize {
        self.workers.len() + 1
    }

    /// Runs `f` on environment `i` (e.g. to read its state or change its task).
    pub fn with_env<R>(&mut self, i: usize, f: impl FnOnce(&mut dyn Env) -> R) -> R {
        assert!(i < self.len(), "environment {i} of {}", self.len());
        let chunk = self.starts.partition_point(|&s| s <= i) - 1;
        let local = i - self.starts[chunk];
        if chunk == 0 {
            f(self.own[local].as_mut())
        } else {
            let mut envs = lock(&self.workers[chunk - 1].chunk);
            f(envs[local].as_mut())
        }
    }

    /// Resets environment i with `seeds[i]`.
    pub fn reset(&mut self, seeds: &[u64], out: &mut BatchStep) -> Result<(), EnvError> {
        if seeds.len() != self.len() {
            return Err(EnvError::Batch(format!(
                "{} seeds for {} environments",
                seeds.len(),
                self.len()
            )));
        }
        self.dispatch(Command::Reset, &[], seeds, out)
    }

    /// Steps every environment with its action. All actions are checked first, so a bad
    /// one returns an error with no environment stepped.
    pub fn step(&mut self, actions: &[f32], out: &mut BatchStep) -> Result<(), EnvError> {
        let act_dim = self.name.act_dim();
        if actions.len() != self.len() * act_dim {
            return Err(EnvError::ActionLength {
                env: self.name.into(),
                expected: self.len() * act_dim,
                got: actions.len(),
            });
        }
        for a in actions.chunks(act_dim) {
            check_action(self.name, a)?;
        }
        self.dispatch(Command::Step, actions, &[], out)
    }

    fn dispatch(
        &mut self,
        command: Command,
        actions: &[f32],
        seeds: &[u64],
        out: &mut BatchStep,
    ) -> Result<(), EnvError> {
        let (act_dim, obs_dim) = (self.name.act_dim(), self.name.obs_dim());
        out.resize(self.len(), obs_dim);
        self.epoch += 1;
        // Hand each worker its part, then start it.
        for (k, w) in self.workers.iter().enumerate() {
            let (a, b) = (self.starts[k + 1], self.starts[k + 2]);
            {
                let mut job = lock(&w.shared.job);
                job.command = command;
                match command {
                    Command::Step => job
                        .actions
                        .copy_from_slice(&actions[a * act_dim..b * act_dim]),
                    Command::Reset => job.seeds.copy_from_slice(&seeds[a..b]),
                }
            }
            w.shared.epoch.store(self.epoch, Ordering::Release);
            if let Some(t) = &w.thread {
                t.thread().unpark();
            }
        }
        // Our own chunk: rows 0..own_len of `out`.
        let own_len = self.starts[1];
        let mut result = run(
            &mut self.own,
            command,
            &actions[..actions.len().min(own_len * act_dim)],
            &seeds[..seeds.len().min(own_len)],
            out,
            act_dim,
            obs_dim,
        );
        // Collect the workers' parts.
        for (k, w) in self.workers.iter().enumerate() {
            let start = Instant::now();
            let mut spins = 0u32;
            while w.shared.done.load(Ordering::Acquire) != self.epoch {
                spins = spins.wrapping_add(1);
                if !spins.is_multiple_of(256) || start.elapsed() < SPIN {
                    std::hint::spin_loop();
                } else {
                    std::thread::yield_now();
                }
            }
            let (a, b) = (self.starts[k + 1], self.starts[k + 2]);
            let mut job = lock(&w.shared.job);
            out.obs[a * obs_dim..b * obs_dim].copy_from_slice(&job.out.obs);
            out.rewards[a..b].copy_from_slice(&job.out.rewards);
            out.terminated[a..b].copy_from_slice(&job.out.terminated);
            out.truncated[a..b].copy_from_slice(&job.out.truncated);
            let r = std::mem::replace(&mut job.result, Ok(()));
            if result.is_ok() {
                result = r;
            }
        }
        result
    }
}

impl Drop for BatchEnv {
    fn drop(&mut self) {
        for w in &self.workers {
            w.shared.stop.store(true, Ordering::Release);
            if let Some(t) = &w.thread {
                t.thread().unpark();
            }
        }
        for w in &mut self.workers {
            if let Some(t) = w.thread.take() {
                let _ = t.join();
            }
        }
    }
}
