//! Data-parallel meta-training: each meta-step's task minibatch is split over peers, every
//! peer computes its share of the meta-gradient with the tensor engine, burn-collective's
//! all-reduce sums the shares, and every process applies the same Adam step.
//!
//! A process runs `--peers` local peers, one thread each. On the CPU they share its default
//! device. With `--nodes M`, M processes (on one machine or several) do the same, and
//! burn-collective's global level sums across them: node 0 serves the coordinator at
//! `--coordinator`, and every node serves its part of the sums at `--node-address`.
//!
//! Node 0 alone writes the run folder (logs, evaluations, checkpoints, the export). The other
//! nodes read the same configuration, data and, on `--resume`, checkpoint. At the start the
//! nodes compare a fingerprint of the configuration, the step and the parameters. At every
//! step they compare a hash of the minibatch they sampled. A disagreement stops the run by
//! name, and so does a peer that fails or stops answering.

use std::time::Duration;

use anyhow::{bail, Result};

/// Most peers of a run, over all nodes: the agreement checks sum 16-bit values in f32, exact
/// up to 2^24.
pub const MAX_PEERS: usize = 256;

/// How a run is spread over peers and nodes (the defaults: one process, no collective).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ScaleOut {
    /// Peers (threads) in this process.
    pub peers: usize,
    /// Processes of the run.
    pub nodes: u32,
    /// This process's number, `0..nodes`; node 0 writes the run folder.
    pub node: u32,
    /// `HOST:PORT` of the coordinator, served by node 0 (with more than one node).
    pub coordinator: Option<String>,
    /// `HOST:PORT` at which the other nodes reach this one (with more than one node).
    pub node_address: Option<String>,
    /// How long a peer waits for the others before the run stops.
    pub timeout: Duration,
}

impl Default for ScaleOut {
    fn default() -> Self {
        Self {
            peers: 1,
            nodes: 1,
            node: 0,
            coordinator: None,
            node_address: None,
            timeout: Duration::from_secs(300),
        }
    }
}

impl ScaleOut {
    /// One peer in one process: the ordinary run.
    pub fn is_single(&self) -> bool {
        self.peers == 1 && self.nodes == 1
    }

    /// Whether this process writes the run folder.
    pub fn is_leader(&self) -> bool {
        self.node == 0
    }

    /// Peers over all nodes.
    pub fn total_peers(&self) -> usize {
        self.peers * self.nodes as usize
    }

    /// Global number of local peer `local`.
    pub fn peer_id(&self, local: usize) -> usize {
        self.node as usize * self.peers + local
    }

    /// The tasks `[start, end)` of a minibatch of `tasks` that global peer `peer` computes:
    /// contiguous, as even as the counts allow.
    pub fn task_range(&self, peer: usize, tasks: usize) -> (usize, usize) {
        let p = self.total_peers();
        (tasks * peer / p, tasks * (peer + 1) / p)
    }

    /// Every setting, against a minibatch of `tasks_per_step` tasks.
    pub fn validate(&self, tasks_per_step: usize) -> Result<()> {
        if self.peers == 0 || self.nodes == 0 {
            bail!("--peers and --nodes must be at least 1");
        }
        if self.total_peers() > MAX_PEERS {
            bail!(
                "--peers x --nodes is {}; at most {MAX_PEERS} peers are supported",
                self.total_peers()
            );
        }
        if self.node >= self.nodes {
            bail!("--node {} is not below --nodes {}", self.node, self.nodes);
        }
        if self.total_peers() > tasks_per_step {
            bail!(
                "{} peers for {tasks_per_step} tasks per meta-step: every peer needs at least \
                 one task (fewer peers, or a larger macaw.outer.tasks_per_step)",
                self.total_peers()
            );
        }
        if self.timeout.is_zero() {
            bail!("--peer-timeout must be at least 1 second");
        }
        if self.nodes > 1 {
            for (flag, value) in [
                ("--coordinator", &self.coordinator),
                ("--node-address", &self.node_address),
            ] {
                match value {
                    None => bail!("{flag} HOST:PORT is needed with --nodes {}", self.nodes),
                    Some(v) => {
                        host_port(v).map_err(|e| anyhow::anyhow!("{flag} {v}: {e}"))?;
                    }
                }
            }
        } else if self.node != 0 || self.coordinator.is_some() || self.node_address.is_some() {
            bail!("--node, --coordinator and --node-address belong to runs with --nodes 2 or more");
        }
        Ok(())
    }
}

/// `(host, port)` of `HOST:PORT` (a leading `ws://` is accepted).
pub fn host_port(address: &str) -> Result<(String, u16)> {
    let a = address.strip_prefix("ws://").unwrap_or(address);
    let Some((host, port)) = a.rsplit_once(':') else {
        bail!("expected HOST:PORT");
    };
    let port: u16 = port
        .parse()
        .map_err(|_| anyhow::anyhow!("the port {port:?} is not a number in 1..=65535"))?;
    if host.is_empty() || port == 0 {
        bail!("expected HOST:PORT with a host and a port in 1..=65535");
    }
    Ok((host.to_string(), port))
}

/// A 64-bit FNV-1a hash for the agreement checks, fed part by part (each part ends with a
/// separator, so that `ab` and `a`, `b` differ) without copying the values it reads.
#[derive(Clone, Copy, Debug)]
pub struct Fingerprint(u64);

impl Default for Fingerprint {
    fn default() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
}

impl Fingerprint {
    fn mix(&mut self, byte: u8) {
        self.0 ^= u64::from(byte);
        self.0 = self.0.wrapping_mul(0x0100_0000_01b3);
    }

    /// Adds one part of bytes.
    pub fn bytes(mut self, part: &[u8]) -> Self {
        part.iter().for_each(|&b| self.mix(b));
        self.mix(0xff);
        self
    }

    /// Adds one part of f32 values (their little-endian bytes).
    pub fn floats(mut self, part: &[f32]) -> Self {
        part.iter()
            .flat_map(|v| v.to_le_bytes())
            .for_each(|b| self.mix(b));
        self.mix(0xff);
        self
    }

    /// The hash.
    pub fn finish(self) -> u64 {
        self.0
    }
}

/// A 64-bit value as four 16-bit chunks, each exact in f32 (and so is their sum over up to
/// [`MAX_PEERS`] peers).
pub fn chunks(h: u64) -> [f32; 4] {
    std::array::from_fn(|i| ((h >> (16 * i)) & 0xffff) as f32)
}

#[cfg(feature = "collective")]
pub use imp::{print_line, Peers};

/// Writes a line to standard output.
#[cfg(not(feature = "collective"))]
pub fn print_line(line: &str) {
    println!("{line}");
}

/// Stand-in of the data-parallel peers in a build without feature `collective`: starting
/// them is an error that names the feature.
#[cfg(not(feature = "collective"))]
pub struct Peers<B> {
    never: std::convert::Infallible,
    _backend: std::marker::PhantomData<B>,
}

#[cfg(not(feature = "collective"))]
impl<B: burn::tensor::backend::Backend> Peers<B> {
    /// Always the error that names the missing feature.
    pub fn start(
        _: &ScaleOut,
        _: &macaw_core::ModelLayout,
        _: &macaw_core::MacawConfig,
    ) -> Result<Self> {
        bail!(
            "this build has no data-parallel meta-training: build with `cargo run -p native \
             --release --features collective -- meta-train --peers N ...`"
        )
    }

    /// Never called: no value exists.
    pub fn agree(&mut self, _: u64, _: u64) -> Result<()> {
        match self.never {}
    }

    /// Never called: no value exists.
    pub fn step(
        &mut self,
        _: &mut macaw_core::MetaLearner<B>,
        _: &macaw_core::batch::MetaBatch,
        _: u64,
    ) -> Result<macaw_core::MetaReport> {
        match self.never {}
    }
}

#[cfg(feature = "collective")]
mod imp {
    use std::marker::PhantomData;
    use std::panic::{catch_unwind, AssertUnwindSafe};
    use std::str::FromStr;
    use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
    use std::sync::Arc;
    use std::time::Instant;

    use anyhow::{bail, Context, Result};
    use burn::tensor::backend::Backend;
    use burn::tensor::{Tensor, TensorData, TensorPrimitive};
    use burn_collective::{
        all_reduce, finish_collective, register, reset_collective, AllReduceStrategy,
        CollectiveConfig, PeerId, ReduceOperation,
    };
    use burn_communication::Address;
    use macaw_core::batch::{MetaBatch, TaskBatch};
    use macaw_core::meta::gradient_share;
    use macaw_core::{HostBatch, MacawConfig, MetaLearner, MetaReport, ModelLayout, Params};

    use super::{chunks, host_port, Fingerprint, ScaleOut};

    /// Values ahead of the gradients in a reduced vector: the objective, the four terms and
    /// the four chunks of the minibatch hash.
    const HEAD: usize = 9;

    enum Job {
        /// Compute this peer's gradient share, then sum over the peers.
        Share {
            step: u64,
            params: Arc<Vec<Vec<f32>>>,
            inner: Vec<HostBatch>,
            outer: Vec<HostBatch>,
            total_tasks: usize,
            check: [f32; 4],
        },
        /// Sum these values over the peers.
        Reduce(Vec<f32>),
    }

    type Answer = (usize, Result<Vec<f32>, String>);

    /// The local peers of this process, each a thread waiting for its part of a meta-step.
    pub struct Peers<B: Backend> {
        scale: ScaleOut,
        /// One per local peer; dropping them (with the `Peers`) ends the peer threads.
        jobs: Vec<Sender<Job>>,
        answers: Receiver<Answer>,
        _backend: PhantomData<B>,
    }

    fn address(host_port_text: &str) -> Result<Address> {
        let (host, port) = host_port(host_port_text)?;
        Address::from_str(&format!("ws://{host}:{port}"))
            .map_err(|e| anyhow::anyhow!("{host_port_text} is not an address: {e:?}"))
    }

    impl<B: Backend> Peers<B> {
        /// Starts the local peers (and, on node 0 of several, the coordinator) for models
        /// of `layout` trained with `config`.
        pub fn start(scale: &ScaleOut, layout: &ModelLayout, config: &MacawConfig) -> Result<Self> {
            scale.validate(config.outer.tasks_per_step)?;
            quiet_collective_panics();
            reset_quietly::<B>();
            let mut collective = CollectiveConfig::default()
                .with_num_devices(scale.peers)
                .with_local_all_reduce_strategy(AllReduceStrategy::Centralized);
            if scale.nodes > 1 {
                let coordinator = scale.coordinator.as_deref().unwrap_or_default();
                let node = scale.node_address.as_deref().unwrap_or_default();
                let (_, node_port) = host_port(node)?;
                if scale.is_leader() {
                    start_coordinator(coordinator)?;
                }
                ensure_free(node_port).with_context(|| format!("--node-address {node}"))?;
                collective = collective
                    .with_num_nodes(scale.nodes)
                    .with_global_address(address(coordinator)?)
                    .with_node_address(address(node)?)
                    .with_data_service_port(node_port)
                    .with_global_all_reduce_strategy(AllReduceStrategy::Tree(2));
                quiet_stdout()?;
            }
            let (answer_tx, answers) = mpsc::channel();
            let mut jobs = Vec::new();
            for local in 0..scale.peers {
                let (tx, rx) = mpsc::channel();
                jobs.push(tx);
                let id = PeerId::from(scale.peer_id(local));
                let (collective, layout, config) =
                    (collective.clone(), layout.clone(), config.clone());
                let answer_tx = answer_tx.clone();
                std::thread::Builder::new()
                    .name(format!("peer-{}", scale.peer_id(local)))
                    .spawn(move || {
                        peer_loop::<B>(local, id, collective, &layout, &config, rx, answer_tx)
                    })
                    .context("starting a peer thread")?;
            }
            Ok(Self {
                scale: scale.clone(),
                jobs,
                answers,
                _backend: PhantomData,
            })
        }

        /// Checks that every node starts from the same configuration, step and parameters:
        /// `fingerprint` is this node's hash of them.
        pub fn agree(&mut self, fingerprint: u64, step: u64) -> Result<()> {
            let own = chunks(fingerprint);
            for tx in &self.jobs {
                let _ = tx.send(Job::Reduce(own.to_vec()));
            }
            let sum = self.collect().with_context(|| {
                format!("checking that the nodes start from the same run (step {step})")
            })?;
            if !matches_sum(&sum, &own, self.scale.total_peers()) {
                bail!(
                    "the nodes do not start from the same run: node {} has another configuration, \
                     step or set of parameters than the others (give every node the same \
                     --config, --data and, with --resume, the same checkpoint)",
                    self.scale.node
                );
            }
            Ok(())
        }

        /// One data-parallel meta-step of `learner` on `batch` (meta-step `step + 1`).
        pub fn step(
            &mut self,
            learner: &mut MetaLearner<B>,
            batch: &MetaBatch,
            step: u64,
        ) -> Result<MetaReport> {
            let tasks = batch.inner.len();
            let check = chunks(batch_hash(batch));
            let params = Arc::new(learner.host_params().to_vec());
            for (local, tx) in self.jobs.iter().enumerate() {
                let (a, b) = self.scale.task_range(self.scale.peer_id(local), tasks);
                let _ = tx.send(Job::Share {
                    step: step + 1,
                    params: params.clone(),
                    inner: batch.inner[a..b].to_vec(),
                    outer: batch.outer[a..b].to_vec(),
                    total_tasks: tasks,
                    check,
                });
            }
            let sum = self.collect()?;
            if sum.len() < HEAD || !matches_sum(&sum[5..HEAD], &check, self.scale.total_peers()) {
                bail!(
                    "the nodes sampled different minibatches (node {} differs from the sum): \
                     give every node the same data folder and configuration",
                    self.scale.node
                );
            }
            let mut grads = Vec::with_capacity(learner.layout.tensors.len());
            let mut at = HEAD;
            for t in &learner.layout.tensors {
                let n = t.numel();
                let Some(g) = sum.get(at..at + n) else {
                    bail!("the summed meta-gradient is too short for the model");
                };
                grads.push(g.to_vec());
                at += n;
            }
            let terms = [sum[1], sum[2], sum[3], sum[4]].map(f64::from);
            Ok(learner.apply_gradient(f64::from(sum[0]), terms, &grads)?)
        }

        /// The summed vector from every local peer (all the same), or the error of the first
        /// peer that failed or of the wait that ran out.
        fn collect(&mut self) -> Result<Vec<f32>> {
            let deadline = Instant::now() + self.scale.timeout;
            let mut first: Option<Vec<f32>> = None;
            for _ in 0..self.jobs.len() {
                let left = deadline.saturating_duration_since(Instant::now());
                let (local, answer) = match self.answers.recv_timeout(left) {
                    Ok(a) => a,
                    Err(RecvTimeoutError::Timeout) => {
                        reset_quietly::<B>();
                        bail!(
                            "no answer from the other peers within {} s: a peer or node stopped \
                             or cannot be reached (this is node {} of {}; --peer-timeout sets \
                             the wait)",
                            self.scale.timeout.as_secs(),
                            self.scale.node,
                            self.scale.nodes
                        );
                    }
                    Err(RecvTimeoutError::Disconnected) => {
                        bail!("the peer threads are gone")
                    }
                };
                match answer {
                    Ok(v) => {
                        if let Some(f) = &first {
                            if f.len() != v.len()
                                || f.iter().zip(&v).any(|(a, b)| a.to_bits() != b.to_bits())
                            {
                                bail!("the peers' sums differ");
                            }
                        } else {
                            first = Some(v);
                        }
                    }
                    Err(e) => {
                        // Frees the peers that wait in the all-reduce for the failed one.
                        reset_quietly::<B>();
                        bail!(
                            "peer {} (node {}) failed: {e}",
                            self.scale.peer_id(local),
                            self.scale.node
                        );
                    }
                }
            }
            first.context("no local peers")
        }
    }

    /// Resets burn-collective's local state, which frees peers waiting in an all-reduce; its
    /// panic when the local server already died (a dropped connection) is not a second error.
    fn reset_quietly<B: Backend>() {
        EXPECTED_PANIC.with(|e| e.set(true));
        let _ = catch_unwind(reset_collective::<B>);
        EXPECTED_PANIC.with(|e| e.set(false));
    }

    /// Whether `sum` is `peers` times `own`, exactly.
    fn matches_sum(sum: &[f32], own: &[f32], peers: usize) -> bool {
        sum.len() == own.len() && sum.iter().zip(own).all(|(s, o)| *s == o * peers as f32)
    }

    /// A hash of every value of a minibatch.
    fn batch_hash(batch: &MetaBatch) -> u64 {
        batch
            .inner
            .iter()
            .chain(&batch.outer)
            .fold(Fingerprint::default(), |h, b| {
                h.floats(&b.obs)
                    .floats(&b.actions)
                    .floats(&b.mc_return)
                    .floats(&b.terminal_obs)
                    .floats(&b.terminal_discount)
            })
            .finish()
    }

    /// One peer: joins the collective, then waits for jobs, computes, takes part in the
    /// all-reduce and answers, until its job channel closes or a job fails.
    fn peer_loop<B: Backend>(
        local: usize,
        id: PeerId,
        collective: CollectiveConfig,
        layout: &ModelLayout,
        config: &MacawConfig,
        jobs: Receiver<Job>,
        answers: Sender<Answer>,
    ) {
        // Every panic of this thread is caught and reported as this peer's failure.
        EXPECTED_PANIC.with(|e| e.set(true));
        let device = B::Device::default();
        let joined = catch_unwind(AssertUnwindSafe(|| {
            register::<B>(id, device.clone(), collective.clone())
                .map_err(|e| format!("joining the collective: {e:?}"))
        }))
        .unwrap_or_else(|p| Err(panic_text(p.as_ref())));
        if let Err(e) = joined {
            let _ = answers.send((local, Err(e)));
            return;
        }
        while let Ok(job) = jobs.recv() {
            let result = catch_unwind(AssertUnwindSafe(|| -> Result<Vec<f32>, String> {
                let values = match job {
                    Job::Share {
                        step,
                        params,
                        inner,
                        outer,
                        total_tasks,
                        check,
                    } => {
                        test_failure(id, step)?;
                        share_vector::<B>(
                            layout,
                            config,
                            &params,
                            &inner,
                            &outer,
                            total_tasks,
                            check,
                            &device,
                        )
                        .map_err(|e| e.to_string())?
                    }
                    Job::Reduce(v) => {
                        let n = v.len();
                        Tensor::<B, 1>::from_data(TensorData::new(v, [n]), &device)
                    }
                };
                let out =
                    all_reduce::<B>(id, values.into_primitive().tensor(), ReduceOperation::Sum)
                        .map_err(|e| {
                            format!(
                            "the all-reduce broke off ({e:?}): another peer or node stopped or \
                             its connection dropped"
                        )
                        })?;
                Tensor::<B, 1>::from_primitive(TensorPrimitive::Float(out))
                    .into_data()
                    .to_vec::<f32>()
                    .map_err(|e| format!("reading the sum: {e:?}"))
            }))
            .unwrap_or_else(|p| Err(panic_text(p.as_ref())));
            let failed = result.is_err();
            if answers.send((local, result)).is_err() || failed {
                return;
            }
        }
        let _ = catch_unwind(AssertUnwindSafe(|| finish_collective::<B>(id)));
    }

    /// Tests only: `MACAW_TEST_PEER_FAILS=<peer>:<step>` makes that peer fail meta-step
    /// `step`.
    fn test_failure(id: PeerId, step: u64) -> Result<(), String> {
        let Ok(v) = std::env::var("MACAW_TEST_PEER_FAILS") else {
            return Ok(());
        };
        let asked = v
            .split_once(':')
            .and_then(|(p, s)| Some((p.parse::<u32>().ok()?, s.parse::<u64>().ok()?)));
        if asked == Some((id.0, step)) {
            Err(format!(
                "stopped at meta-step {step} by MACAW_TEST_PEER_FAILS (a test)"
            ))
        } else {
            Ok(())
        }
    }

    /// The vector a peer contributes to a meta-step's sum: objective, terms, minibatch
    /// check, then every gradient tensor flattened, in layout order.
    #[allow(clippy::too_many_arguments)]
    fn share_vector<B: Backend>(
        layout: &ModelLayout,
        config: &MacawConfig,
        params: &[Vec<f32>],
        inner: &[HostBatch],
        outer: &[HostBatch],
        total_tasks: usize,
        check: [f32; 4],
        device: &B::Device,
    ) -> Result<Tensor<B, 1>> {
        let params = Params::<B>::from_host(layout, params, device);
        let inner = TaskBatch::<B>::from_host(inner, device)?;
        let outer = TaskBatch::<B>::from_host(outer, device)?;
        let share = gradient_share(layout, config, &params, &inner, &outer, total_tasks)?;
        let mut head = vec![share.objective as f32];
        head.extend(share.terms.map(|t| t as f32));
        head.extend(check);
        let mut parts = vec![Tensor::<B, 1>::from_data(
            TensorData::new(head, [HEAD]),
            device,
        )];
        parts.extend(share.grads.tensors.into_iter().map(|g| {
            let n = g.shape().num_elements();
            g.reshape([n])
        }));
        Ok(Tensor::cat(parts, 0))
    }

    fn panic_text(p: &(dyn std::any::Any + Send)) -> String {
        p.downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| p.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "a panic".into())
    }

    /// Fails when `port` cannot be bound on this machine (another program holds it).
    fn ensure_free(port: u16) -> Result<()> {
        std::net::TcpListener::bind(("0.0.0.0", port))
            .map(drop)
            .with_context(|| format!("port {port} is in use or cannot be bound"))
    }

    /// Serves burn-collective's coordinator at the port of `address` on a thread of its own.
    fn start_coordinator(address: &str) -> Result<()> {
        let (_, port) = host_port(address)?;
        ensure_free(port).with_context(|| format!("--coordinator {address}"))?;
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .context("starting the coordinator's runtime")?;
        std::thread::Builder::new()
            .name("coordinator".into())
            .spawn(move || runtime.block_on(burn_collective::start_global_orchestrator(port)))
            .context("starting the coordinator")?;
        Ok(())
    }

    /// Standard output as it was before [`quiet_stdout`], where that ran.
    static ORIGINAL_STDOUT: std::sync::OnceLock<std::fs::File> = std::sync::OnceLock::new();

    /// Writes a line to standard output, the original one when [`quiet_stdout`] moved it.
    pub fn print_line(line: &str) {
        use std::io::Write;
        match ORIGINAL_STDOUT.get() {
            Some(mut f) => {
                let _ = writeln!(f, "{line}");
            }
            None => println!("{line}"),
        }
    }

    /// burn-collective's global level prints connection lines and INFO logs on standard
    /// output at every all-reduce (thousands per run): file descriptor 1 goes to /dev/null,
    /// and [`print_line`] writes to the original.
    fn quiet_stdout() -> Result<()> {
        use std::os::fd::{AsRawFd, FromRawFd};
        if ORIGINAL_STDOUT.get().is_some() {
            return Ok(());
        }
        let null = std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/null")
            .context("opening /dev/null")?;
        // SAFETY: dup and dup2 on descriptors this process owns; the duplicate is owned by
        // the File from here on.
        let saved = unsafe { libc::dup(1) };
        if saved < 0 {
            bail!(
                "duplicating standard output: {}",
                std::io::Error::last_os_error()
            );
        }
        let original = unsafe { std::fs::File::from_raw_fd(saved) };
        if unsafe { libc::dup2(null.as_raw_fd(), 1) } < 0 {
            bail!(
                "moving standard output: {}",
                std::io::Error::last_os_error()
            );
        }
        let _ = ORIGINAL_STDOUT.set(original);
        Ok(())
    }

    std::thread_local! {
        /// Set where a panic is caught and reported otherwise: in the peer threads, and in
        /// [`reset_quietly`].
        static EXPECTED_PANIC: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
    }

    /// Panics inside burn-collective are caught (its calls run under `catch_unwind`) and the
    /// run stops with its own message; the hook keeps the default report off them:
    /// - an expected one (a reset after the local server died) says nothing;
    /// - one of its network tasks (a node's connection dropped) says one line;
    /// - every other panic gets the default report.
    fn quiet_collective_panics() {
        static ONCE: std::sync::Once = std::sync::Once::new();
        ONCE.call_once(|| {
            let default = std::panic::take_hook();
            std::panic::set_hook(Box::new(move |info| {
                if EXPECTED_PANIC.with(|e| e.get()) {
                    return;
                }
                let network = std::thread::current()
                    .name()
                    .is_some_and(|n| n.starts_with("tokio"));
                if network {
                    eprintln!(
                        "collective: a connection between the nodes failed ({})",
                        panic_text(info.payload())
                    );
                } else {
                    default(info);
                }
            }));
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scale(peers: usize, nodes: u32) -> ScaleOut {
        ScaleOut {
            peers,
            nodes,
            coordinator: (nodes > 1).then(|| "127.0.0.1:3000".into()),
            node_address: (nodes > 1).then(|| "127.0.0.1:3001".into()),
            ..ScaleOut::default()
        }
    }

    /// The peers' task ranges cover the minibatch once, in order, each non-empty.
    #[test]
    fn task_ranges_partition_the_minibatch() {
        for (peers, nodes) in [(1, 1), (2, 1), (1, 2), (3, 1), (2, 2), (5, 1)] {
            let s = scale(peers, nodes);
            for tasks in s.total_peers()..=12 {
                let mut next = 0;
                for p in 0..s.total_peers() {
                    let (a, b) = s.task_range(p, tasks);
                    assert_eq!(a, next);
                    assert!(
                        b > a,
                        "peer {p} of {} has no task of {tasks}",
                        s.total_peers()
                    );
                    next = b;
                }
                assert_eq!(next, tasks);
            }
        }
    }

    #[test]
    fn settings_are_checked_by_name() {
        let err = |s: ScaleOut, tasks: usize| s.validate(tasks).unwrap_err().to_string();
        assert!(err(scale(3, 1), 2).contains("every peer needs at least one task"));
        assert!(err(scale(0, 1), 2).contains("--peers and --nodes"));
        let mut s = scale(1, 2);
        s.node = 2;
        assert!(err(s, 5).contains("--node 2 is not below --nodes 2"));
        let mut s = scale(1, 2);
        s.coordinator = None;
        assert!(err(s, 5).contains("--coordinator HOST:PORT is needed"));
        let mut s = scale(1, 2);
        s.node_address = Some("nohost".into());
        assert!(err(s, 5).contains("--node-address nohost"));
        let mut s = scale(1, 1);
        s.coordinator = Some("127.0.0.1:3000".into());
        assert!(err(s, 5).contains("--nodes 2 or more"));
        assert!(err(scale(MAX_PEERS + 1, 1), 1000).contains("at most 256 peers"));
        scale(2, 2).validate(4).unwrap();
    }

    #[test]
    fn addresses_parse() {
        assert_eq!(
            host_port("127.0.0.1:3000").unwrap(),
            ("127.0.0.1".into(), 3000)
        );
        assert_eq!(host_port("ws://node-b:41").unwrap(), ("node-b".into(), 41));
        for bad in ["node-b", "node-b:0", ":5", "node-b:port", "node-b:70000"] {
            assert!(host_port(bad).is_err(), "{bad}");
        }
    }

    /// The agreement checks compare sums of 16-bit chunks in f32: exact up to MAX_PEERS.
    #[test]
    fn chunk_sums_are_exact() {
        let h = u64::MAX;
        for c in chunks(h) {
            assert_eq!(c * MAX_PEERS as f32, (65_535 * MAX_PEERS) as f32);
            assert_eq!((c * MAX_PEERS as f32) as u64, 65_535 * MAX_PEERS as u64);
        }
        assert_ne!(
            Fingerprint::default().bytes(b"a").bytes(b"b").finish(),
            Fingerprint::default().bytes(b"ab").finish()
        );
    }

    #[cfg(not(feature = "collective"))]
    #[test]
    fn a_build_without_the_feature_says_how_to_get_it() {
        let config = macaw_core::MacawConfig::default();
        let layout = macaw_core::ModelLayout::new(&config.net, 4, 2, (0.1, 0.1), 0.1);
        let err = Peers::<macaw_core::Cpu>::start(&scale(2, 1), &layout, &config)
            .err()
            .unwrap();
        assert!(err.to_string().contains("--features collective"), "{err}");
    }
}
