//! Few-shot classification with MAML over the same layers (appendix C.1): N-way K-shot
//! episodes, an inner loop of SGD steps on the support set's cross-entropy with learned
//! per-tensor step sizes, the outer cross-entropy of the query set, exact second-order
//! meta-gradients by default. The images are flat `f32` vectors; the data sets live with the
//! caller (see [`GlyphSet`]).

use burn::backend::Autodiff;
use burn::tensor::activation::{log_softmax, softmax};
use burn::tensor::backend::Backend;
use burn::tensor::{Tensor, TensorData};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::config::{AdamConfig, LayerKind, MetaGradient, NetConfig};
use crate::error::MacawError;
use crate::layout::{inverse_softplus, single_mlp, Group, MlpSpec, TensorSpec};
use crate::nets::{self, MlpState};
use crate::optim::Adam;
use crate::params::{scalar, Params};

/// Side of the square images.
pub const IMAGE_SIDE: usize = 28;
/// Pixels per image.
pub const IMAGE_LEN: usize = IMAGE_SIDE * IMAGE_SIDE;

/// Most classes per episode, and most support and query examples per class.
pub const MAX_EPISODE_SIZE: usize = 1024;

/// The three models of figure 7.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FewShotModel {
    /// Weight-transform layers, 128 units, latent 32.
    Wt,
    /// Plain layers, 128 units (equal width).
    Plain,
    /// Plain layers, 1150 units (about equal parameters).
    PlainWide,
}

/// Everything of a few-shot MAML run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FewShotConfig {
    /// Classes per episode.
    pub ways: usize,
    /// Support examples per class.
    pub shots: usize,
    /// Query examples per class.
    pub queries: usize,
    /// Network (hidden widths, layer kind, latent size).
    pub net: NetConfig,
    /// Inner SGD steps.
    pub inner_steps: usize,
    /// Initial inner step size (softplus of the raw step size).
    pub inner_lr: f64,
    /// Whether the step sizes are meta-learned.
    pub learn_step_sizes: bool,
    /// Episodes per meta-step.
    pub meta_batch: usize,
    /// Adam learning rate of the network.
    pub outer_lr: f64,
    /// Adam learning rate of the step sizes.
    pub step_size_lr: f64,
    /// Exact or first-order meta-gradient.
    pub meta_gradient: MetaGradient,
    /// Adam constants.
    pub adam: AdamConfig,
}

impl Default for FewShotConfig {
    fn default() -> Self {
        Self::for_model(FewShotModel::Wt)
    }
}

impl FewShotConfig {
    /// 20-way 1-shot with the given model of figure 7.
    pub fn for_model(model: FewShotModel) -> Self {
        let (kind, width) = match model {
            FewShotModel::Wt => (LayerKind::WeightTransform, 128),
            FewShotModel::Plain => (LayerKind::Plain, 128),
            FewShotModel::PlainWide => (LayerKind::Plain, 1150),
        };
        let net = NetConfig {
            hidden: vec![width; 4],
            head_hidden: vec![],
            advantage_head: false,
            layer_kind: kind,
            latent_dim: 32,
            wt_init_range: 0.1,
            z_init_scale: 1.0,
        };
        Self {
            ways: 20,
            shots: 1,
            queries: 5,
            net,
            inner_steps: 1,
            inner_lr: 0.1,
            learn_step_sizes: true,
            meta_batch: 8,
            outer_lr: 1e-3,
            step_size_lr: 1e-3,
            meta_gradient: MetaGradient::SecondOrder,
            adam: AdamConfig::default(),
        }
    }

    /// Checks every number: `ways`, `shots` and `queries` in `1..=`[`MAX_EPISODE_SIZE`],
    /// `inner_steps` in `1..=`[`crate::config::MAX_INNER_STEPS`], `meta_batch` in
    /// `1..=`[`crate::config::MAX_TASKS_PER_STEP`], the network as in
    /// [`NetConfig::validate`], the learning rates positive and finite (`inner_lr` also with
    /// a finite raw value ln(e^x - 1), so below about 709) and Adam's constants.
    pub fn validate(&self) -> Result<(), MacawError> {
        use crate::config::{check_count, MAX_INNER_STEPS, MAX_TASKS_PER_STEP};
        check_count("ways", self.ways, MAX_EPISODE_SIZE)?;
        check_count("shots", self.shots, MAX_EPISODE_SIZE)?;
        check_count("queries", self.queries, MAX_EPISODE_SIZE)?;
        check_count("inner_steps", self.inner_steps, MAX_INNER_STEPS)?;
        check_count("meta_batch", self.meta_batch, MAX_TASKS_PER_STEP)?;
        self.net.validate()?;
        for (name, v) in [
            ("inner_lr", self.inner_lr),
            ("outer_lr", self.outer_lr),
            ("step_size_lr", self.step_size_lr),
        ] {
            if !(v.is_finite() && v > 0.0 && (v as f32).is_normal()) {
                return Err(MacawError::Config(format!(
                    "{name} must be positive and finite (as f32), got {}",
                    v
                )));
            }
        }
        if !(inverse_softplus(self.inner_lr) as f32).is_finite() {
            return Err(MacawError::Config(format!(
                "inner_lr must be below 709 (its raw value ln(e^x - 1) overflows), got {}",
                self.inner_lr
            )));
        }
        self.adam.validate("adam")
    }

    /// Layer widths input -> hidden -> ways.
    pub fn widths(&self) -> Vec<usize> {
        let mut w = vec![IMAGE_LEN];
        w.extend(&self.net.hidden);
        w.push(self.ways);
        w
    }

    /// Tensors and layers of the classifier.
    pub fn layout(&self) -> (Vec<TensorSpec>, MlpSpec) {
        single_mlp(
            &self.net,
            "classifier",
            &self.widths(),
            inverse_softplus(self.inner_lr),
        )
    }

    /// Parameter count as the paper states it for weight-transform models (the transform
    /// matrices alone: sum of d_in * d_out * c) or, for plain models, weights and biases;
    /// per layer as the layer kind defines it (`LayerKind::paper_count`).
    pub fn paper_param_count(&self) -> usize {
        let kind = self.net.layer_kind;
        self.widths()
            .windows(2)
            .map(|p| kind.paper_count(&self.net, p[0], p[1]))
            .sum()
    }

    /// Every network scalar (z, W^wt and b^wt of weight-transform layers; no step sizes).
    pub fn full_param_count(&self) -> usize {
        self.layout()
            .0
            .iter()
            .filter(|t| t.group == Group::Policy)
            .map(TensorSpec::numel)
            .sum()
    }
}

/// A labelled image collection: `classes[c][i]` is image `i` of class `c`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GlyphSet {
    /// Images per class, each [`IMAGE_LEN`] values in [0, 1].
    pub classes: Vec<Vec<Vec<f32>>>,
}

impl GlyphSet {
    /// Number of classes.
    pub fn len(&self) -> usize {
        self.classes.len()
    }

    /// Whether there is no class.
    pub fn is_empty(&self) -> bool {
        self.classes.is_empty()
    }

    /// The procedurally generated substitute for Omniglot (never Omniglot itself):
    /// `characters` random characters of 2-4 quadratic strokes, `instances` drawings each with
    /// per-instance jitter of the control points and a small random affine transform, seeded.
    pub fn generated(characters: usize, instances: usize, seed: u64) -> Self {
        Self::generated_at(characters, instances, seed, IMAGE_SIDE)
    }

    /// [`GlyphSet::generated`] drawn at `side` x `side` pixels (105 writes the same glyphs
    /// at Omniglot's file resolution).
    pub fn generated_at(characters: usize, instances: usize, seed: u64, side: usize) -> Self {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let classes = (0..characters)
            .map(|_| {
                let strokes: Vec<[[f32; 2]; 3]> = (0..rng.random_range(2..=4))
                    .map(|_| {
                        std::array::from_fn(|_| {
                            [rng.random_range(0.15..0.85), rng.random_range(0.15..0.85)]
                        })
                    })
                    .collect();
                (0..instances)
                    .map(|_| draw_instance(&strokes, side, &mut rng))
                    .collect()
            })
            .collect();
        Self { classes }
    }

    /// Checks that every class has enough images of the right size.
    pub fn validate(&self, per_class: usize) -> Result<(), MacawError> {
        for (c, imgs) in self.classes.iter().enumerate() {
            if imgs.len() < per_class {
                return Err(MacawError::Data(format!(
                    "class {c} has {} images, an episode needs {per_class}",
                    imgs.len()
                )));
            }
            if let Some(i) = imgs.iter().position(|im| im.len() != IMAGE_LEN) {
                return Err(MacawError::Data(format!(
                    "class {c} image {i} is not {IMAGE_SIDE} x {IMAGE_SIDE}"
                )));
            }
        }
        Ok(())
    }
}

/// Rasterises one jittered drawing of a character.
fn draw_instance(strokes: &[[[f32; 2]; 3]], side: usize, rng: &mut impl Rng) -> Vec<f32> {
    let mut img = vec![0.0f32; side * side];
    let angle: f32 = rng.random_range(-0.15..0.15);
    let scale: f32 = rng.random_range(0.9..1.1);
    let shift = [
        rng.random_range(-0.05..0.05f32),
        rng.random_range(-0.05..0.05f32),
    ];
    let (sin, cos) = angle.sin_cos();
    let radius = 1.1f32 * side as f32 / IMAGE_SIDE as f32;
    for stroke in strokes {
        let p: Vec<[f32; 2]> = stroke
            .iter()
            .map(|q| {
                let j = [
                    q[0] + rng.random_range(-0.04..0.04),
                    q[1] + rng.random_range(-0.04..0.04),
                ];
                let c = [j[0] - 0.5, j[1] - 0.5];
                [
                    0.5 + scale * (cos * c[0] - sin * c[1]) + shift[0],
                    0.5 + scale * (sin * c[0] + cos * c[1]) + shift[1],
                ]
            })
            .collect();
        for k in 0..=24 {
            let t = k as f32 / 24.0;
            let u = 1.0 - t;
            let x = (u * u * p[0][0] + 2.0 * u * t * p[1][0] + t * t * p[2][0]) * side as f32;
            let y = (u * u * p[0][1] + 2.0 * u * t * p[1][1] + t * t * p[2][1]) * side as f32;
            let (x0, x1) = (
                (x - radius).floor().max(0.0) as usize,
                ((x + radius).ceil() as usize).min(side - 1),
            );
            let (y0, y1) = (
                (y - radius).floor().max(0.0) as usize,
                ((y + radius).ceil() as usize).min(side - 1),
            );
            for py in y0..=y1 {
                for px in x0..=x1 {
                    let d = ((px as f32 + 0.5 - x).powi(2) + (py as f32 + 0.5 - y).powi(2)).sqrt();
                    if d <= radius {
                        img[py * side + px] = 1.0;
                    }
                }
            }
        }
    }
    img
}

/// Episodes of several tasks as tensors.
#[derive(Clone, Debug)]
pub struct Episodes<B: Backend> {
    /// Support images `[T, ways * shots, IMAGE_LEN]`.
    pub support_x: Tensor<B, 3>,
    /// One-hot support labels `[T, ways * shots, ways]`.
    pub support_y: Tensor<B, 3>,
    /// Query images `[T, ways * queries, IMAGE_LEN]`.
    pub query_x: Tensor<B, 3>,
    /// One-hot query labels `[T, ways * queries, ways]`.
    pub query_y: Tensor<B, 3>,
}

impl<B: Backend> Episodes<B> {
    /// Draws `tasks` episodes from `set` (classes distinct within an episode, images distinct
    /// within a class).
    pub fn sample(
        set: &GlyphSet,
        cfg: &FewShotConfig,
        tasks: usize,
        rng: &mut impl Rng,
        device: &B::Device,
    ) -> Result<Self, MacawError> {
        cfg.validate()?;
        if set.len() < cfg.ways {
            return Err(MacawError::Data(format!(
                "{} classes, a {}-way episode needs more",
                set.len(),
                cfg.ways
            )));
        }
        set.validate(cfg.shots + cfg.queries)?;
        let (ns, nq) = (cfg.ways * cfg.shots, cfg.ways * cfg.queries);
        let (mut sx, mut sy, mut qx, mut qy) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for _ in 0..tasks {
            let classes = rand::seq::index::sample(rng, set.len(), cfg.ways).into_vec();
            for (label, &c) in classes.iter().enumerate() {
                let mut idx: Vec<usize> = (0..set.classes[c].len()).collect();
                idx.shuffle(rng);
                let one_hot = (0..cfg.ways).map(|k| if k == label { 1.0 } else { 0.0 });
                for (j, &i) in idx[..cfg.shots + cfg.queries].iter().enumerate() {
                    let (x, y) = if j < cfg.shots {
                        (&mut sx, &mut sy)
                    } else {
                        (&mut qx, &mut qy)
                    };
                    x.extend_from_slice(&set.classes[c][i]);
                    y.extend(one_hot.clone());
                }
            }
        }
        let t3 = |v: Vec<f32>, n: usize, w: usize| {
            Tensor::<B, 3>::from_data(TensorData::new(v, [tasks, n, w]), device)
        };
        Ok(Self {
            support_x: t3(sx, ns, IMAGE_LEN),
            support_y: t3(sy, ns, cfg.ways),
            query_x: t3(qx, nq, IMAGE_LEN),
            query_y: t3(qy, nq, cfg.ways),
        })
    }

    fn map<B2: Backend>(&self, f: impl Fn(Tensor<B, 3>) -> Tensor<B2, 3>) -> Episodes<B2> {
        Episodes {
            support_x: f(self.support_x.clone()),
            support_y: f(self.support_y.clone()),
            query_x: f(self.query_x.clone()),
            query_y: f(self.query_y.clone()),
        }
    }
}

/// Mean cross-entropy per task (`[T]`) of logits against one-hot labels.
fn cross_entropy<B: Backend>(logits: Tensor<B, 3>, labels: Tensor<B, 3>) -> Tensor<B, 1> {
    let t = logits.dims()[0];
    (log_softmax(logits, 2) * labels)
        .sum_dim(2)
        .mean_dim(1)
        .neg()
        .reshape([t])
}

/// Adapts the classifier on the support sets; returns the adapted state.
pub(crate) fn adapt_classifier<B: Backend>(
    mlp: &MlpSpec,
    cfg: &FewShotConfig,
    params: &Params<B>,
    support_x: &Tensor<B, 3>,
    support_y: &Tensor<B, 3>,
) -> MlpState<B> {
    let first_order = cfg.meta_gradient == MetaGradient::FirstOrder;
    let mut state = MlpState::initial(mlp, params);
    let n = support_x.dims()[1] as f64;
    for _ in 0..cfg.inner_steps {
        let thetas = if first_order {
            state.detach()
        } else {
            state.thetas()
        };
        let trace = nets::forward(mlp, &thetas, support_x.clone());
        let d_logits = (softmax(trace.output(), 2) - support_y.clone()).div_scalar(n);
        let (grads, _) = nets::backward(mlp, &thetas, &trace, d_logits, None);
        state = state.step(mlp, params, grads, first_order);
    }
    state
}

/// Query cross-entropy (mean over tasks, `[1]`) and accuracy of the adapted classifier.
pub fn episode_loss<B: Backend>(
    mlp: &MlpSpec,
    cfg: &FewShotConfig,
    params: &Params<B>,
    ep: &Episodes<B>,
) -> (Tensor<B, 1>, f64) {
    let adapted = adapt_classifier(mlp, cfg, params, &ep.support_x, &ep.support_y);
    let logits = nets::forward(mlp, &adapted.thetas(), ep.query_x.clone()).output();
    let predicted = logits.clone().detach().argmax(2);
    let truth = ep.query_y.clone().argmax(2);
    let correct = predicted.equal(truth).int().float().mean();
    let loss = cross_entropy(logits, ep.query_y.clone()).mean();
    (loss, scalar(correct))
}

/// Few-shot meta-training state.
#[derive(Clone, Debug)]
pub struct FewShotLearner<B: Backend> {
    /// Configuration.
    pub config: FewShotConfig,
    /// Tensor specifications.
    pub specs: Vec<TensorSpec>,
    /// Layers.
    pub mlp: MlpSpec,
    /// Parameters.
    pub params: Params<B>,
    host: Vec<Vec<f32>>,
    optimizer: Adam,
}

impl<B: Backend> FewShotLearner<B> {
    /// Fresh parameters from a seed.
    ///
    /// # Panics
    /// If the configuration is not valid ([`FewShotConfig::validate`]); [`Self::try_new`]
    /// returns the error instead.
    pub fn new(config: FewShotConfig, seed: u64, device: &B::Device) -> Self {
        Self::try_new(config, seed, device).unwrap_or_else(|e| panic!("{e}"))
    }

    /// Fresh parameters from a seed, or the error of an invalid configuration.
    pub fn try_new(
        config: FewShotConfig,
        seed: u64,
        device: &B::Device,
    ) -> Result<Self, MacawError> {
        config.validate()?;
        let (specs, mlp) = config.layout();
        let params = Params::init_specs(&specs, seed, device);
        let lrs = specs
            .iter()
            .map(|t| match t.group {
                Group::Adaptation if config.learn_step_sizes => config.step_size_lr,
                Group::Adaptation => 0.0,
                _ => config.outer_lr,
            })
            .collect();
        let sizes: Vec<usize> = specs.iter().map(TensorSpec::numel).collect();
        let optimizer = Adam::new(&sizes, lrs, config.adam.clone());
        let host = params.to_host();
        Ok(Self {
            config,
            specs,
            mlp,
            params,
            host,
            optimizer,
        })
    }

    /// One meta-step; returns (query loss, query accuracy) before the update.
    pub fn step(&mut self, ep: &Episodes<B>) -> Result<(f64, f64), MacawError> {
        let leaves = Params::<Autodiff<B>>::leaves(&self.params);
        let ep_a = ep.map(Tensor::<Autodiff<B>, 3>::from_inner);
        let (loss, acc) = episode_loss(&self.mlp, &self.config, &leaves, &ep_a);
        let grads = leaves.grads(&loss.backward()).into_host();
        let loss = scalar(loss);
        if !loss.is_finite() || grads.iter().flatten().any(|g| !g.is_finite()) {
            return Err(MacawError::NonFinite(format!(
                "few-shot meta-step {}: loss {loss}",
                self.optimizer.step + 1
            )));
        }
        self.optimizer.update(&mut self.host, &grads);
        let device = self.params.tensors[0].device();
        self.params = Params {
            tensors: self
                .specs
                .iter()
                .zip(&self.host)
                .map(|(s, v)| Tensor::from_data(TensorData::new(v.clone(), s.shape), &device))
                .collect(),
        };
        Ok((loss, acc))
    }

    /// Mean query accuracy over `episodes` held-out episodes and its 95 % confidence
    /// half-width (normal approximation over episodes).
    pub fn evaluate(
        &self,
        set: &GlyphSet,
        episodes: usize,
        seed: u64,
    ) -> Result<(f64, f64), MacawError> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let device = self.params.tensors[0].device();
        let accs: Vec<f64> = (0..episodes)
            .map(|_| {
                let ep = Episodes::<B>::sample(set, &self.config, 1, &mut rng, &device)?;
                Ok(episode_loss(&self.mlp, &self.config, &self.params, &ep).1)
            })
            .collect::<Result<_, MacawError>>()?;
        let n = accs.len() as f64;
        let mean = accs.iter().sum::<f64>() / n;
        let var = accs.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
        Ok((mean, 1.96 * (var / n).sqrt()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Each case breaks one number of a figure-7 configuration; validation names the field.
    #[test]
    fn every_number_is_checked_with_a_named_error() {
        for model in [
            FewShotModel::Wt,
            FewShotModel::Plain,
            FewShotModel::PlainWide,
        ] {
            FewShotConfig::for_model(model).validate().unwrap();
        }
        type Edit = fn(&mut FewShotConfig);
        let cases: Vec<(&str, Edit)> = vec![
            ("ways", |c| c.ways = 0),
            ("ways", |c| c.ways = MAX_EPISODE_SIZE + 1),
            ("shots", |c| c.shots = 0),
            ("shots", |c| c.shots = usize::MAX),
            ("queries", |c| c.queries = 0),
            ("queries", |c| c.queries = MAX_EPISODE_SIZE + 1),
            ("inner_steps", |c| c.inner_steps = 0),
            ("inner_steps", |c| c.inner_steps = 100_000),
            ("meta_batch", |c| c.meta_batch = 0),
            ("meta_batch", |c| c.meta_batch = 1 << 30),
            ("net.hidden[2]", |c| c.net.hidden[2] = 0),
            ("net.latent_dim", |c| c.net.latent_dim = 0),
            ("net.wt_init_range", |c| c.net.wt_init_range = 0.0),
            ("net.z_init_scale", |c| c.net.z_init_scale = f64::NAN),
            ("inner_lr", |c| c.inner_lr = 0.0),
            ("inner_lr", |c| c.inner_lr = f64::NAN),
            ("inner_lr must be below 709", |c| c.inner_lr = 1e3),
            ("outer_lr", |c| c.outer_lr = -1.0),
            ("step_size_lr", |c| c.step_size_lr = f64::INFINITY),
            ("adam.beta1", |c| c.adam.beta1 = 1.0),
            ("adam.beta2", |c| c.adam.beta2 = 1.0),
            ("adam.eps", |c| c.adam.eps = 0.0),
        ];
        for (i, (needle, edit)) in cases.iter().enumerate() {
            let mut c = FewShotConfig::default();
            edit(&mut c);
            let e = c.validate().expect_err(needle);
            assert!(
                e.to_string().contains(needle),
                "case {i}: {e} lacks {needle:?}"
            );
            let learner = FewShotLearner::<crate::backend::Cpu>::try_new(c, 0, &Default::default());
            assert!(learner.is_err(), "case {i}: try_new accepted it");
        }
    }
}
