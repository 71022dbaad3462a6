//! # macaw-web
//!
//! The browser binding of `macaw-core`: load an exported model (the model file of
//! [`macaw_core::model_file`]), adapt it on one task's batch, act. A thin layer in the manner
//! of burn's `mnist-inference-web`: one class, [`MacawPolicy`], whose methods check their
//! inputs, call the core and turn every error into a JavaScript exception with a message.
//! It owns no model logic: adaptation is [`macaw_core::Adapter`], acting is
//! [`macaw_core::Actor`].
//!
//! The same file builds natively (`cargo test -p macaw-web`) and for
//! `wasm32-unknown-unknown` (`wasm-pack build web`); `wasm_bindgen` attributes apply on wasm
//! only.

#![warn(missing_docs)]

use std::fmt;

use macaw_core::{
    model_file, Actor, Adapter, Cpu, HostBatch, MacawConfig, MacawError, MacawModel, TaskBuffer,
    Trajectory,
};

#[cfg(target_family = "wasm")]
use wasm_bindgen::prelude::*;

pub mod batch_file;
mod clock;
mod families;
#[cfg(feature = "webgpu")]
pub mod webgpu;

pub use families::task_families;

/// An error for JavaScript: on wasm it becomes a thrown `Error` whose `message` is the text.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct WebError(String);

impl WebError {
    /// An error with this message.
    pub fn new(message: impl Into<String>) -> Self {
        Self(message.into())
    }

    /// The message.
    pub fn message(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for WebError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for WebError {}

impl From<MacawError> for WebError {
    fn from(e: MacawError) -> Self {
        Self(e.to_string())
    }
}

#[cfg(target_family = "wasm")]
impl From<WebError> for JsValue {
    fn from(e: WebError) -> Self {
        JsError::new(&e.0).into()
    }
}

/// Result of every method.
pub type WebResult<T> = Result<T, WebError>;

/// Installs the panic hook that prints Rust panics to the browser console, once.
fn init() {
    #[cfg(target_family = "wasm")]
    {
        static ONCE: std::sync::Once = std::sync::Once::new();
        ONCE.call_once(|| std::panic::set_hook(Box::new(console_error_panic_hook::hook)));
    }
}

fn check_finite(what: &str, values: &[f32]) -> WebResult<()> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(i) => Err(WebError(format!(
            "{what} contains NaN or infinite values (first at index {i})"
        ))),
        None => Ok(()),
    }
}

/// Most transitions of one adaptation batch (typed arrays or episodes): the core's
/// [`macaw_core::config::MAX_BATCH_SIZE`], 2^20.
pub const MAX_TRANSITIONS: usize = macaw_core::config::MAX_BATCH_SIZE;
/// Most inner steps [`MacawPolicy::set_inner_steps`] accepts: the core's
/// [`macaw_core::config::MAX_INNER_STEPS`], 100.
pub const MAX_INNER_STEPS: usize = macaw_core::config::MAX_INNER_STEPS;
/// Most iterations of one [`MacawPolicy::bench_act`], 10^7.
pub const MAX_BENCH_ITERATIONS: usize = 10_000_000;

/// `a * b`, or an error naming `what` where it exceeds `limit` (or `usize`, 32 bits on wasm).
fn checked_size(what: &str, a: usize, b: usize, limit: usize) -> WebResult<usize> {
    match a.checked_mul(b) {
        Some(p) if p <= limit => Ok(p),
        _ => Err(WebError(format!(
            "{what}: {a} x {b} values are more than the {limit} allowed"
        ))),
    }
}

/// Largest model `random_init` makes, in f32 values (1 GiB): a larger request would exhaust
/// the wasm memory and abort the module instead of failing with an error.
const MAX_RANDOM_PARAMS: u128 = 1 << 28;

/// A coarse upper bound of the parameter count of a configuration, computed without overflow
/// before the core derives its layout (whose sizes are `usize`, 32 bits on wasm).
fn check_model_size(config: &MacawConfig, obs_dim: usize, act_dim: usize) -> WebResult<()> {
    let net = &config.net;
    let c = net.latent_dim as u128;
    // Every layer as a weight-transform layer: W^wt [P, c], b^wt [P], z [c], 3 step sizes.
    let chain = |d_in: usize, hidden: &[usize], d_out: usize| -> u128 {
        let widths: Vec<u128> = std::iter::once(d_in)
            .chain(hidden.iter().copied())
            .chain(std::iter::once(d_out))
            .map(|w| w as u128)
            .collect();
        widths
            .windows(2)
            .map(|w| (w[0] * w[1] + w[1]) * (c + 1) + c + 3)
            .sum()
    };
    let head_in = net.hidden.last().copied().unwrap_or(0) + act_dim;
    let total = chain(obs_dim, &net.hidden, act_dim)
        + chain(obs_dim, &net.hidden, 1)
        + chain(head_in, &net.head_hidden, 1);
    if total > MAX_RANDOM_PARAMS {
        return Err(WebError(format!(
            "a model of observation size {obs_dim}, action size {act_dim} and this configuration \
             would hold about {total} values, more than the {MAX_RANDOM_PARAMS} allowed"
        )));
    }
    Ok(())
}

/// A batch of `n` transitions from row-major arrays: `obs`, `actions`, `mc_return`,
/// `terminal_obs`, `terminal_discount` (the fields of [`HostBatch`]); checked by the adapter.
fn arrays_batch(info: &macaw_core::model::ModelInfo, arrays: [&[f32]; 5]) -> HostBatch {
    let [obs, actions, mc_return, terminal_obs, terminal_discount] = arrays;
    HostBatch {
        obs_dim: info.obs_dim,
        act_dim: info.act_dim,
        len: mc_return.len(),
        obs: obs.to_vec(),
        actions: actions.to_vec(),
        mc_return: mc_return.to_vec(),
        terminal_obs: terminal_obs.to_vec(),
        terminal_discount: terminal_discount.to_vec(),
    }
}

/// Whole episodes as an environment in the page records them (see `adaptEpisodes`).
struct Episodes<'a> {
    obs: &'a [f32],
    actions: &'a [f32],
    rewards: &'a [f32],
    last_obs: &'a [f32],
    lengths: &'a [u32],
    terminated: &'a [u8],
}

/// Every transition of recorded episodes as a batch: the core computes the Monte-Carlo
/// returns, terminal observations and discounts with the model's `loss.gamma`.
fn episodes_batch(
    info: &macaw_core::model::ModelInfo,
    episodes: Episodes<'_>,
) -> WebResult<HostBatch> {
    let Episodes {
        obs,
        actions,
        rewards,
        last_obs,
        lengths,
        terminated,
    } = episodes;
    let (o, a) = (info.obs_dim, info.act_dim);
    let k = lengths.len();
    if k == 0 || lengths.contains(&0) {
        return Err(WebError::new("every episode needs at least one step"));
    }
    // Summed in u64: the lengths are u32 and usize is 32 bits on wasm, where a plain sum wraps.
    let total: u64 = lengths.iter().map(|&l| u64::from(l)).sum();
    let n = match usize::try_from(total) {
        Ok(n) if n <= MAX_TRANSITIONS => n,
        _ => {
            return Err(WebError(format!(
                "episodes: {total} steps in all, more than the {MAX_TRANSITIONS} allowed"
            )))
        }
    };
    let values = usize::MAX;
    for (what, got, want) in [
        (
            "obs",
            obs.len(),
            checked_size("episodes: obs", n, o, values)?,
        ),
        (
            "actions",
            actions.len(),
            checked_size("episodes: actions", n, a, values)?,
        ),
        ("rewards", rewards.len(), n),
        (
            "last_obs",
            last_obs.len(),
            checked_size("episodes: last_obs", k, o, values)?,
        ),
        ("terminated", terminated.len(), k),
    ] {
        if got != want {
            return Err(WebError(format!(
                "episodes: {what} has {got} values, expected {want} ({k} episodes, {n} steps)"
            )));
        }
    }
    for (what, v) in [
        ("obs", obs),
        ("actions", actions),
        ("rewards", rewards),
        ("last_obs", last_obs),
    ] {
        check_finite(what, v)?;
    }
    let gamma = info.config.loss.gamma;
    let mut buffer = TaskBuffer::new(o, a);
    let mut start = 0;
    for (e, &len) in lengths.iter().enumerate() {
        let steps = start..start + len as usize;
        let traj = Trajectory {
            obs: steps
                .clone()
                .map(|t| obs[t * o..(t + 1) * o].to_vec())
                .collect(),
            actions: steps
                .clone()
                .map(|t| actions[t * a..(t + 1) * a].to_vec())
                .collect(),
            rewards: rewards[steps.clone()].to_vec(),
            last_obs: last_obs[e * o..(e + 1) * o].to_vec(),
            terminated: terminated[e] != 0,
        };
        buffer.push(&traj, gamma)?;
        start = steps.end;
    }
    let all: Vec<usize> = (0..buffer.len()).collect();
    Ok(buffer.gather(&all))
}

/// Checks a batch against a model: its sizes, then its values.
fn check_batch(info: &macaw_core::model::ModelInfo, batch: &HostBatch) -> WebResult<()> {
    let (o, a) = (info.obs_dim, info.act_dim);
    if batch.len > MAX_TRANSITIONS {
        return Err(WebError(format!(
            "batch has {} transitions, more than the {MAX_TRANSITIONS} allowed",
            batch.len
        )));
    }
    if batch.obs_dim != o || batch.act_dim != a {
        return Err(WebError(format!(
            "batch has observation/action sizes {}/{}, the model expects {o}/{a}",
            batch.obs_dim, batch.act_dim
        )));
    }
    batch.validate()?;
    Ok(())
}

/// A MACAW model ready to adapt and act. Holds the model (with the initial layer states
/// computed once at load) and the current policy: the meta-policy after loading or
/// [`MacawPolicy::reset`], the adapted policy after [`MacawPolicy::adapt`].
#[cfg_attr(target_family = "wasm", wasm_bindgen)]
pub struct MacawPolicy {
    adapter: Adapter<Cpu>,
    actor: Actor,
    adapted: bool,
    load_ms: f64,
    adapt_ms: f64,
    act_us: f64,
}

impl MacawPolicy {
    /// The policy of a loaded or initialised model; an error if its unadapted policy has
    /// NaN or infinite weights (finite parameters can still overflow in W^wt z + b).
    fn from_model(model: MacawModel<Cpu>, start_ms: f64) -> WebResult<Self> {
        let adapter = Adapter::new(model);
        let actor = adapter.meta_actor();
        if !actor.is_finite() {
            return Err(WebError::new(
                "the model's unadapted policy has NaN or infinite weights",
            ));
        }
        Ok(Self {
            adapter,
            actor,
            adapted: false,
            load_ms: clock::now_ms() - start_ms,
            adapt_ms: f64::NAN,
            act_us: f64::NAN,
        })
    }

    fn info(&self) -> &macaw_core::model::ModelInfo {
        &self.adapter.model().info
    }

    /// Adapts on a host batch (checked first) and makes the adapted policy current.
    pub fn adapt_host(&mut self, batch: &HostBatch) -> WebResult<f64> {
        check_batch(self.info(), batch)?;
        let start = clock::now_ms();
        let actor = self.adapter.adapt(batch)?;
        self.adapt_ms = clock::now_ms() - start;
        self.actor = actor;
        self.adapted = true;
        Ok(self.adapt_ms)
    }

    fn check_obs(&self, obs: &[f32]) -> WebResult<()> {
        let want = self.info().obs_dim;
        if obs.len() != want {
            return Err(WebError(format!(
                "observation has {} values, the model expects {want}",
                obs.len()
            )));
        }
        check_finite("observation", obs)
    }
}

#[cfg_attr(target_family = "wasm", wasm_bindgen)]
impl MacawPolicy {
    /// Loads a model file (bytes of a `.safetensors` model as written by
    /// `macaw_core::model_file::to_bytes`). Throws if the bytes are not a valid model.
    #[cfg_attr(target_family = "wasm", wasm_bindgen(constructor))]
    pub fn new(model_bytes: &[u8]) -> WebResult<MacawPolicy> {
        init();
        let start = clock::now_ms();
        let model = model_file::from_bytes::<Cpu>(model_bytes, &Default::default())
            .map_err(|e| WebError(format!("cannot load model: {e}")))?;
        Self::from_model(model, start)
    }

    /// A freshly initialised (untrained) model of the given sizes, for benchmarks and demos
    /// without a trained model. `config_json` is a `MacawConfig` as JSON (missing fields take
    /// their defaults); `undefined` or empty means the standard configuration.
    #[cfg_attr(target_family = "wasm", wasm_bindgen(js_name = randomInit))]
    pub fn random_init(
        env_id: &str,
        obs_dim: usize,
        act_dim: usize,
        seed: u32,
        config_json: Option<String>,
    ) -> WebResult<MacawPolicy> {
        init();
        let start = clock::now_ms();
        let config = match config_json.as_deref().map(str::trim) {
            None | Some("") => MacawConfig::default(),
            Some(json) => serde_json::from_str(json)
                .map_err(|e| WebError(format!("configuration is not valid: {e}")))?,
        };
        config.validate()?;
        check_model_size(&config, obs_dim, act_dim)?;
        let model = MacawModel::init(
            env_id,
            obs_dim,
            act_dim,
            config,
            seed as u64,
            &Default::default(),
        )?;
        Self::from_model(model, start)
    }

    /// The model as a model file (bytes).
    #[cfg_attr(target_family = "wasm", wasm_bindgen(js_name = toBytes))]
    pub fn to_bytes(&self) -> Vec<u8> {
        model_file::to_bytes(self.adapter.model())
    }

    /// Observation size.
    #[cfg_attr(target_family = "wasm", wasm_bindgen(getter = obsDim))]
    pub fn obs_dim(&self) -> usize {
        self.info().obs_dim
    }

    /// Action size.
    #[cfg_attr(target_family = "wasm", wasm_bindgen(getter = actDim))]
    pub fn act_dim(&self) -> usize {
        self.info().act_dim
    }

    /// Environment (task family) id the model was trained for.
    #[cfg_attr(target_family = "wasm", wasm_bindgen(getter = envId))]
    pub fn env_id(&self) -> String {
        self.info().env_id.clone()
    }

    /// Value and policy steps of one adaptation (`inner.steps` of the configuration unless
    /// overridden with [`MacawPolicy::set_inner_steps`]).
    #[cfg_attr(target_family = "wasm", wasm_bindgen(getter = innerSteps))]
    pub fn inner_steps(&self) -> usize {
        self.adapter.model().config().inner.steps
    }

    /// Adaptation batch size the model was meta-trained with (`inner.batch_size`).
    #[cfg_attr(target_family = "wasm", wasm_bindgen(getter = batchSize))]
    pub fn batch_size(&self) -> usize {
        self.adapter.model().config().inner.batch_size
    }

    /// Meta-training steps the model has had.
    #[cfg_attr(target_family = "wasm", wasm_bindgen(getter = trainSteps))]
    pub fn train_steps(&self) -> f64 {
        self.info().train_steps as f64
    }

    /// Whether the current policy is adapted (false after loading and after `reset`).
    #[cfg_attr(target_family = "wasm", wasm_bindgen(getter))]
    pub fn adapted(&self) -> bool {
        self.adapted
    }

    /// Milliseconds the model took to load (parse, check, initial layer states).
    #[cfg_attr(target_family = "wasm", wasm_bindgen(getter = loadMs))]
    pub fn load_ms(&self) -> f64 {
        self.load_ms
    }

    /// Milliseconds of the last adaptation (NaN before the first).
    #[cfg_attr(target_family = "wasm", wasm_bindgen(getter = adaptMs))]
    pub fn adapt_ms(&self) -> f64 {
        self.adapt_ms
    }

    /// Mean microseconds per action of the last [`MacawPolicy::bench_act`] (NaN before).
    #[cfg_attr(target_family = "wasm", wasm_bindgen(getter = actUs))]
    pub fn act_us(&self) -> f64 {
        self.act_us
    }

    /// Everything about the model except its tensors (environment, sizes, normalisation,
    /// training steps, the whole configuration) as JSON.
    #[cfg_attr(target_family = "wasm", wasm_bindgen(js_name = infoJson))]
    pub fn info_json(&self) -> String {
        serde_json::to_string(self.info()).expect("model info serialises")
    }

    /// Overrides the number of value and policy steps of later adaptations
    /// (1 <= k <= [`MAX_INNER_STEPS`]).
    #[cfg_attr(target_family = "wasm", wasm_bindgen(js_name = setInnerSteps))]
    pub fn set_inner_steps(&mut self, steps: usize) -> WebResult<()> {
        if steps == 0 {
            return Err(WebError::new("inner steps must be at least 1"));
        }
        if steps > MAX_INNER_STEPS {
            return Err(WebError(format!(
                "inner steps must be at most {MAX_INNER_STEPS}, got {steps}"
            )));
        }
        if steps != self.inner_steps() {
            let mut model = self.adapter.model().clone();
            model.info.config.inner.steps = steps;
            self.adapter = Adapter::new(model);
        }
        Ok(())
    }

    /// Adapts the model on one task's transitions and makes the adapted policy current;
    /// returns the milliseconds it took. Row-major typed arrays of `n` transitions:
    /// `obs` `[n, obs_dim]`, `actions` `[n, act_dim]`, `mc_return` `[n]`,
    /// `terminal_obs` `[n, obs_dim]`, `terminal_discount` `[n]`.
    #[cfg_attr(target_family = "wasm", wasm_bindgen)]
    pub fn adapt(
        &mut self,
        obs: &[f32],
        actions: &[f32],
        mc_return: &[f32],
        terminal_obs: &[f32],
        terminal_discount: &[f32],
    ) -> WebResult<f64> {
        let batch = arrays_batch(
            self.info(),
            [obs, actions, mc_return, terminal_obs, terminal_discount],
        );
        self.adapt_host(&batch)
    }

    /// Adapts on a batch file (see [`batch_file`]): task `task` of its transitions.
    #[cfg_attr(target_family = "wasm", wasm_bindgen(js_name = adaptBatchFile))]
    pub fn adapt_batch_file(&mut self, bytes: &[u8], task: usize) -> WebResult<f64> {
        let batch = batch_file::read(bytes, task, self.obs_dim(), self.act_dim())?;
        self.adapt_host(&batch)
    }

    /// Adapts on whole episodes, as an environment in the page records them; the core
    /// computes the Monte-Carlo returns, terminal observations and discounts (with the
    /// model's `loss.gamma`) and every transition is used. Row-major, episodes one after the
    /// other: `obs` `[n, obs_dim]`, `actions` `[n, act_dim]`, `rewards` `[n]`; per episode
    /// `last_obs` `[k, obs_dim]` (the observation after its last step), `lengths` `[k]` and
    /// `terminated` `[k]` (1 where it ended by termination, 0 where the time limit cut it).
    #[cfg_attr(target_family = "wasm", wasm_bindgen(js_name = adaptEpisodes))]
    pub fn adapt_episodes(
        &mut self,
        obs: &[f32],
        actions: &[f32],
        rewards: &[f32],
        last_obs: &[f32],
        lengths: &[u32],
        terminated: &[u8],
    ) -> WebResult<f64> {
        let batch = episodes_batch(
            self.info(),
            Episodes {
                obs,
                actions,
                rewards,
                last_obs,
                lengths,
                terminated,
            },
        )?;
        self.adapt_host(&batch)
    }

    /// Goes back to the unadapted meta-policy.
    #[cfg_attr(target_family = "wasm", wasm_bindgen)]
    pub fn reset(&mut self) {
        self.actor = self.adapter.meta_actor();
        self.adapted = false;
    }

    /// The action (tanh of the policy mean) for one observation.
    #[cfg_attr(target_family = "wasm", wasm_bindgen)]
    pub fn act(&mut self, obs: &[f32]) -> WebResult<Vec<f32>> {
        let mut out = vec![0.0; self.act_dim()];
        self.act_into(obs, &mut out)?;
        Ok(out)
    }

    /// Writes the action for one observation into `out` (a Float32Array of the action size).
    #[cfg_attr(target_family = "wasm", wasm_bindgen(js_name = actInto))]
    pub fn act_into(&mut self, obs: &[f32], out: &mut [f32]) -> WebResult<()> {
        self.check_obs(obs)?;
        if out.len() != self.act_dim() {
            return Err(WebError(format!(
                "action buffer has {} values, the model gives {}",
                out.len(),
                self.act_dim()
            )));
        }
        self.actor.act_into(obs, out)?;
        check_finite("action", out)
    }

    /// Acts `iterations` times (0 counts as 1, at most [`MAX_BENCH_ITERATIONS`]) on `obs`
    /// and returns the mean microseconds per action (also kept in `actUs`). Timer
    /// resolution in browsers is coarse, hence the loop.
    #[cfg_attr(target_family = "wasm", wasm_bindgen(js_name = benchAct))]
    pub fn bench_act(&mut self, obs: &[f32], iterations: usize) -> WebResult<f64> {
        self.check_obs(obs)?;
        if iterations > MAX_BENCH_ITERATIONS {
            return Err(WebError(format!(
                "benchAct: at most {MAX_BENCH_ITERATIONS} iterations, got {iterations}"
            )));
        }
        let n = iterations.max(1);
        let mut out = vec![0.0; self.act_dim()];
        let start = clock::now_ms();
        for _ in 0..n {
            self.actor.act_into(obs, &mut out)?;
        }
        self.act_us = (clock::now_ms() - start) * 1e3 / n as f64;
        Ok(self.act_us)
    }
}
