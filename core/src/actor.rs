//! Acting: the policy mean tanh(MLP(obs)) with W* and b* materialised once into plain f32
//! arrays, so an action costs one pass over the weights and no tensor dispatch.

use burn::tensor::backend::Backend;
use burn::tensor::Tensor;

use crate::adapt::{adapt, AdaptOptions, InitialStates};
use crate::batch::HostBatch;
use crate::error::MacawError;
use crate::host::{AdaptedThetas, HostModel};
use crate::layout::ModelLayout;
use crate::model::MacawModel;
use crate::nets::PolicyState;

/// One dense layer y = x W + b, W row-major `d_in x d_out`.
#[derive(Clone, Debug, PartialEq)]
struct Dense {
    d_in: usize,
    d_out: usize,
    w: Vec<f32>,
    b: Vec<f32>,
}

/// `y += x W`, skipping the rows of W where x is 0 (after a ReLU, about half of them): the
/// layers of an actor where the AVX2 kernel of [`crate::host::skinny`] does not run (CPUs
/// without AVX2 and FMA, wasm).
fn add_x_w(l: &Dense, x: &[f32], y: &mut [f32]) {
    for (&xi, row) in x.iter().zip(l.w.chunks_exact(l.d_out)) {
        if xi != 0.0 {
            for (yj, wj) in y.iter_mut().zip(row) {
                *yj += xi * wj;
            }
        }
    }
}

/// `y = x W + b` (then ReLU with `relu`) into `out[..d_out]`; `out` has room for d_out
/// rounded up to 8. On the AVX2 kernel of [`crate::host::skinny`] where the CPU has AVX2 and
/// FMA (the output row stays in registers while W streams past), else [`add_x_w`].
fn dense(l: &Dense, x: &[f32], out: &mut [f32], relu: bool) {
    let padded = &mut out[..l.d_out.div_ceil(8) * 8];
    padded[..l.d_out].copy_from_slice(&l.b);
    if !crate::host::skinny::row_times_w_padded(padded, x, &l.w, l.d_out) {
        add_x_w(l, x, &mut padded[..l.d_out]);
    }
    if relu {
        // A comparison, not f32::max: in wasm, max is a call into the maths library.
        padded[..l.d_out]
            .iter_mut()
            .for_each(|v| *v = if *v > 0.0 { *v } else { 0.0 });
    }
}

/// A deterministic policy ready to act.
#[derive(Clone, Debug, PartialEq)]
pub struct Actor {
    layers: Vec<Dense>,
    obs_mean: Option<Vec<f32>>,
    obs_std: Option<Vec<f32>>,
    buf: [Vec<f32>; 2],
}

impl Actor {
    /// Materialises the policy body of task `task` from per-layer thetas (`[T, P]`).
    pub fn from_thetas<B: Backend>(
        layout: &ModelLayout,
        thetas: &[Tensor<B, 2>],
        task: usize,
    ) -> Self {
        let host: Vec<Vec<f32>> = thetas
            .iter()
            .map(|theta| {
                let rows = theta.dims()[0];
                let row = theta.clone().narrow(0, task.min(rows - 1), 1);
                row.into_data().convert::<f32>().to_vec().expect("f32")
            })
            .collect();
        Self::from_host_thetas(layout, &host)
    }

    /// Materialises a policy body from per-layer thetas in host memory (W* row-major, then b*).
    pub(crate) fn from_host_thetas(layout: &ModelLayout, thetas: &[Vec<f32>]) -> Self {
        let layers: Vec<Dense> = layout
            .policy
            .layers
            .iter()
            .zip(thetas)
            .map(|(spec, v)| {
                let nw = spec.d_in * spec.d_out;
                Dense {
                    d_in: spec.d_in,
                    d_out: spec.d_out,
                    w: v[..nw].to_vec(),
                    b: v[nw..nw + spec.d_out].to_vec(),
                }
            })
            .collect();
        Self::from_layers(layers)
    }

    /// A policy from plain dense layers `(d_in, d_out, W row-major d_in x d_out, b)`, ReLU
    /// between them, tanh of the last layer's outputs (for policies trained elsewhere, such
    /// as the PEARL baseline's). Checks that the sizes chain and every weight is finite.
    pub fn from_dense(layers: Vec<(usize, usize, Vec<f32>, Vec<f32>)>) -> Result<Self, MacawError> {
        if layers.is_empty() {
            return Err(MacawError::Config(
                "a policy needs at least one layer".into(),
            ));
        }
        let mut prev: Option<usize> = None;
        let mut dense = Vec::with_capacity(layers.len());
        for (i, (d_in, d_out, w, b)) in layers.into_iter().enumerate() {
            if d_in == 0 || d_out == 0 || w.len() != d_in * d_out || b.len() != d_out {
                return Err(MacawError::Config(format!(
                    "layer {i}: {} weights and {} biases for {d_in} -> {d_out}",
                    w.len(),
                    b.len()
                )));
            }
            if let Some(p) = prev.filter(|&p| p != d_in) {
                return Err(MacawError::Config(format!(
                    "layer {i} takes {d_in} inputs, the layer before gives {p}"
                )));
            }
            prev = Some(d_out);
            dense.push(Dense { d_in, d_out, w, b });
        }
        let actor = Self::from_layers(dense);
        if !actor.is_finite() {
            return Err(MacawError::Data("policy weights are not finite".into()));
        }
        Ok(actor)
    }

    fn from_layers(layers: Vec<Dense>) -> Self {
        let width = layers
            .iter()
            .map(|l| l.d_out.max(l.d_in))
            .max()
            .unwrap_or(0);
        Self {
            layers,
            obs_mean: None,
            obs_std: None,
            // Room for whole vectors past the widest layer (see `dense`).
            buf: [
                vec![0.0; width.div_ceil(8) * 8],
                vec![0.0; width.div_ceil(8) * 8],
            ],
        }
    }

    /// The unadapted policy of a model.
    pub fn meta<B: Backend>(model: &MacawModel<B>) -> Self {
        let state = PolicyState::initial(&model.layout, &model.params);
        Self::from_thetas(&model.layout, &state.body.thetas(), 0).with_normalization(model)
    }

    fn with_normalization<B: Backend>(mut self, model: &MacawModel<B>) -> Self {
        self.obs_mean = model.info.obs_mean.clone();
        self.obs_std = model.info.obs_std.clone();
        self
    }

    /// The same policy for observations that lack the last `n` inputs of the first layer,
    /// as if they were zero (the multi-task baseline's task one-hot at test time, when the
    /// task is unknown).
    pub fn without_trailing_inputs(mut self, n: usize) -> Result<Self, MacawError> {
        let first = self
            .layers
            .first_mut()
            .ok_or_else(|| MacawError::Config("policy has no layers".into()))?;
        if n >= first.d_in {
            return Err(MacawError::Config(format!(
                "cannot drop {n} of the policy's {} inputs",
                first.d_in
            )));
        }
        if self.obs_mean.is_some() {
            return Err(MacawError::Config(
                "dropping inputs of a policy with observation normalisation is not supported"
                    .into(),
            ));
        }
        first.d_in -= n;
        first.w.truncate(first.d_in * first.d_out);
        Ok(self)
    }

    /// Whether every weight is finite.
    pub fn is_finite(&self) -> bool {
        self.layers.iter().all(|l| {
            crate::host::kernels::all_finite(&l.w) && crate::host::kernels::all_finite(&l.b)
        })
    }

    /// Observation size.
    pub fn obs_dim(&self) -> usize {
        self.layers[0].d_in
    }

    /// Action size.
    pub fn act_dim(&self) -> usize {
        self.layers.last().map_or(0, |l| l.d_out)
    }

    /// Writes the mean action tanh(MLP(obs)) into `out`, without allocating.
    pub fn act_into(&mut self, obs: &[f32], out: &mut [f32]) -> Result<(), MacawError> {
        if obs.len() != self.obs_dim() || out.len() != self.act_dim() {
            return Err(MacawError::Data(format!(
                "observation of size {} and action buffer of size {}; the policy takes {} and gives {}",
                obs.len(),
                out.len(),
                self.obs_dim(),
                self.act_dim()
            )));
        }
        if obs.iter().any(|v| !v.is_finite()) {
            return Err(MacawError::Data(
                "observation contains NaN or infinite values".into(),
            ));
        }
        let act_dim = self.act_dim();
        let [a, b] = &mut self.buf;
        a[..obs.len()].copy_from_slice(obs);
        if let (Some(m), Some(s)) = (&self.obs_mean, &self.obs_std) {
            for ((x, m), s) in a.iter_mut().zip(m).zip(s) {
                // max(s, 1e-8) as a comparison (see `dense`).
                *x = (*x - m) / if *s > 1e-8 { *s } else { 1e-8 };
            }
        }
        let (mut cur, mut next) = (a, b);
        let n = self.layers.len();
        for (li, l) in self.layers.iter().enumerate() {
            dense(l, &cur[..l.d_in], next, li + 1 < n);
            std::mem::swap(&mut cur, &mut next);
        }
        for (o, v) in out.iter_mut().zip(&cur[..act_dim]) {
            *o = v.tanh();
        }
        Ok(())
    }

    /// The mean action as a new vector.
    pub fn act(&mut self, obs: &[f32]) -> Result<Vec<f32>, MacawError> {
        let mut out = vec![0.0; self.act_dim()];
        self.act_into(obs, &mut out)?;
        Ok(out)
    }
}

/// A model ready to be adapted again and again: its parameters in host memory with W^wt z of
/// every layer computed once, here, instead of at every adaptation; adaptation runs on the
/// host engine ([`crate::host::HostModel`]). Cloning copies the parameters.
#[derive(Clone, Debug)]
pub struct Adapter<B: Backend> {
    model: MacawModel<B>,
    host: HostModel,
}

impl<B: Backend> Adapter<B> {
    /// Prepares a model.
    pub fn new(model: MacawModel<B>) -> Self {
        let host = HostModel::new(
            model.layout.clone(),
            model.config().clone(),
            model.params.to_host(),
        );
        Self { model, host }
    }

    /// The model.
    pub fn model(&self) -> &MacawModel<B> {
        &self.model
    }

    /// The unadapted policy.
    pub fn meta_actor(&self) -> Actor {
        Actor::from_host_thetas(&self.model.layout, &self.host.meta_policy())
            .with_normalization(&self.model)
    }

    fn adapted(&self, batch: &HostBatch) -> Result<AdaptedThetas, MacawError> {
        check_sizes(&self.model, batch)?;
        self.host.adapt(batch)
    }

    /// Adapts on one task's batch and returns the adapted value function and policy as a
    /// model of plain layers (each layer's adapted W* and b*; no weight transform, no
    /// advantage head), for further gradient steps such as online fine-tuning.
    pub fn adapt_to_plain_model(
        &self,
        batch: &HostBatch,
        device: &B::Device,
    ) -> Result<MacawModel<B>, MacawError> {
        let adapted = self.adapted(batch)?;
        let info = &self.model.info;
        let mut config = info.config.clone();
        config.net.layer_kind = crate::config::LayerKind::Plain;
        config.net.advantage_head = false;
        let layout = crate::model::layout_for(&config, info.obs_dim, info.act_dim);
        let mut host = crate::params::Params::<B>::init(&layout, 0, device).into_host();
        let pairs = layout
            .value
            .layers
            .iter()
            .zip(&adapted.value)
            .chain(layout.policy.layers.iter().zip(&adapted.policy));
        for (spec, theta) in pairs {
            let nw = spec.d_in * spec.d_out;
            host[spec.w] = theta[..nw].to_vec();
            host[spec.b] = theta[nw..nw + spec.d_out].to_vec();
        }
        let params = crate::params::Params::from_host(&layout, &host, device);
        Ok(MacawModel {
            info: crate::model::ModelInfo {
                config,
                ..info.clone()
            },
            layout,
            params,
        })
    }

    /// Adapts on one task's batch (checked first) and returns the adapted policy (computed
    /// in host memory, whatever the model's backend).
    pub fn adapt(&self, batch: &HostBatch) -> Result<Actor, MacawError> {
        let adapted = self.adapted(batch)?;
        adapted_actor(&self.model, &adapted.policy, batch)
    }
}

/// A model adapted on the tensor engine ([`crate::adapt::adapt`]) on the model's own
/// backend, e.g. the GPU, where [`Adapter`]'s host engine (host arrays) does not run. The initial
/// layer states (W^wt z of every layer) are computed once, here. The adapted policy is read
/// back with [`Tensor::into_data_async`], so adaptation never blocks on the device: in a
/// browser, WebGPU allows no other kind of read-back.
#[derive(Clone, Debug)]
pub struct TensorAdapter<B: Backend> {
    model: MacawModel<B>,
    initial: InitialStates<B>,
    device: B::Device,
}

impl<B: Backend> TensorAdapter<B> {
    /// Prepares a model that lives on `device`.
    pub fn new(model: MacawModel<B>, device: &B::Device) -> Self {
        let initial = InitialStates::new(&model.layout, &model.params);
        Self {
            model,
            initial,
            device: device.clone(),
        }
    }

    /// The model.
    pub fn model(&self) -> &MacawModel<B> {
        &self.model
    }

    /// Adapts on one task's batch (checked first) and returns the adapted policy, the same
    /// function as [`Adapter::adapt`] up to rounding.
    pub async fn adapt(&self, batch: &HostBatch) -> Result<Actor, MacawError> {
        let model = &self.model;
        check_sizes(model, batch)?;
        let tasks = crate::batch::TaskBatch::from_host(std::slice::from_ref(batch), &self.device)?;
        let options = AdaptOptions {
            first_order: true,
            adapt_head: false,
        };
        let adapted = adapt(
            &model.layout,
            model.config(),
            &model.params,
            &self.initial,
            &tasks,
            options,
        );
        let mut thetas = Vec::new();
        for theta in adapted.policy.body.thetas() {
            let data = theta.into_data_async().await.map_err(|e| {
                MacawError::Device(format!("cannot read the adapted policy back: {e:?}"))
            })?;
            thetas.push(data.convert::<f32>().into_vec::<f32>().map_err(|e| {
                MacawError::Device(format!("adapted policy has unexpected data: {e:?}"))
            })?);
        }
        adapted_actor(model, &thetas, batch)
    }
}

/// An error unless the batch has the model's observation and action sizes.
fn check_sizes<B: Backend>(model: &MacawModel<B>, batch: &HostBatch) -> Result<(), MacawError> {
    let info = &model.info;
    if batch.obs_dim != info.obs_dim || batch.act_dim != info.act_dim {
        return Err(MacawError::Data(format!(
            "batch has observation/action sizes {}/{}, the model expects {}/{}",
            batch.obs_dim, batch.act_dim, info.obs_dim, info.act_dim
        )));
    }
    Ok(())
}

/// Observations of the adaptation batch the adapted policy is tried on.
const PROBED_OBSERVATIONS: usize = 16;

/// The actor of adapted policy thetas (with the model's normalisation); an error if any
/// weight is not finite, or if it gives a non-finite action for one of the first
/// [`PROBED_OBSERVATIONS`] observations of `batch`: finite weights can still overflow f32
/// in the forward pass, when the batch's values lie far outside the training data's.
fn adapted_actor<B: Backend>(
    model: &MacawModel<B>,
    thetas: &[Vec<f32>],
    batch: &HostBatch,
) -> Result<Actor, MacawError> {
    let mut actor = Actor::from_host_thetas(&model.layout, thetas).with_normalization(model);
    if !actor.is_finite() {
        return Err(MacawError::NonFinite(
            "adapted policy has NaN or infinite weights".into(),
        ));
    }
    let mut action = vec![0.0; actor.act_dim()];
    for (i, obs) in batch
        .obs
        .chunks_exact(batch.obs_dim.max(1))
        .take(PROBED_OBSERVATIONS)
        .enumerate()
    {
        actor.act_into(obs, &mut action)?;
        if action.iter().any(|a| !a.is_finite()) {
            return Err(MacawError::NonFinite(format!(
                "the adapted policy gives a NaN or infinite action for observation {i} of the \
                 batch (its weights overflow f32; are the batch's values far outside the data's?)"
            )));
        }
    }
    // The scratch buffers as a fresh actor has them (they are part of its equality).
    actor.buf.iter_mut().for_each(|b| b.fill(0.0));
    Ok(actor)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dense_layers_act_and_bad_sizes_are_errors() {
        // 2 -> 2 (ReLU) -> 1 (tanh).
        let mut actor = Actor::from_dense(vec![
            (2, 2, vec![1.0, -1.0, 0.5, 2.0], vec![0.0, 0.1]),
            (2, 1, vec![0.3, -0.2], vec![0.05]),
        ])
        .unwrap();
        // h = relu([1 + 0.25, -1 + 1 + 0.1]) = [1.25, 0.1]; y = tanh(0.375 - 0.02 + 0.05).
        let a = actor.act(&[1.0, 0.5]).unwrap();
        assert!((a[0] - 0.405f32.tanh()).abs() < 1e-6, "{a:?}");
        assert!(Actor::from_dense(vec![]).is_err());
        let chain = Actor::from_dense(vec![
            (2, 3, vec![0.0; 6], vec![0.0; 3]),
            (2, 1, vec![0.0; 2], vec![0.0]),
        ]);
        assert!(chain.is_err(), "3 outputs into 2 inputs");
        let nan = Actor::from_dense(vec![(1, 1, vec![f32::NAN], vec![0.0])]);
        assert!(nan.unwrap_err().to_string().contains("finite"));
    }

    /// At widths that are not multiples of the vector width (and one of 100, as at Cheetah
    /// sizes), the actor's kernel gives the plain f64 forward pass, and acting twice gives
    /// the same action.
    #[test]
    fn act_matches_the_plain_forward_pass_at_awkward_widths() {
        let widths = [7usize, 13, 100, 9, 3];
        let wave = |n: usize, s: f32| (0..n).map(|i| (i as f32 * s).sin() * 0.3).collect();
        let layers: Vec<(usize, usize, Vec<f32>, Vec<f32>)> = widths
            .windows(2)
            .enumerate()
            .map(|(i, w)| {
                let s = 0.37 + i as f32 * 0.11;
                (w[0], w[1], wave(w[0] * w[1], s), wave(w[1], s * 2.0))
            })
            .collect();
        let obs: Vec<f32> = wave(widths[0], 1.3);
        let mut x: Vec<f64> = obs.iter().map(|&v| v as f64).collect();
        for (i, (d_in, d_out, w, b)) in layers.iter().enumerate() {
            let mut y: Vec<f64> = b.iter().map(|&v| v as f64).collect();
            for (p, xp) in x.iter().enumerate().take(*d_in) {
                for (j, yj) in y.iter_mut().enumerate() {
                    *yj += xp * w[p * d_out + j] as f64;
                }
            }
            if i + 2 < widths.len() {
                y.iter_mut().for_each(|v| *v = v.max(0.0));
            }
            x = y;
        }
        let mut actor = Actor::from_dense(layers).unwrap();
        let a = actor.act(&obs).unwrap();
        for (j, (&have, want)) in a.iter().zip(&x).enumerate() {
            assert!(
                (have as f64 - want.tanh()).abs() < 1e-5,
                "action {j}: {have} vs {want}"
            );
        }
        assert_eq!(actor.act(&obs).unwrap(), a);
    }
}
