//! Fingerprints of the host engine's results, to show that a change to it leaves every number
//! as it was: the meta-gradient ([`macaw_core::host::meta_gradient`] and
//! [`macaw_core::host::meta_gradient_factored`], f32 and f64) and the adapted parameters
//! ([`macaw_core::host::HostModel::adapt`]) of the committed Cheetah-Vel model on its stored
//! batches, and of freshly initialised models in other configurations (first order, plain
//! layers, two inner steps, maximum likelihood without the advantage head). Each line is an
//! FNV-1a hash over the bits of every value; run it before and after and `diff` the outputs.
//!
//! `cargo run -p macaw-core --example host_probe [models/cheetah-vel]`
use std::path::PathBuf;

use macaw_core::batch::read_batch_file;
use macaw_core::config::{LayerKind, MetaGradient, PolicyLoss};
use macaw_core::host::adapt::Advantage;
use macaw_core::host::graph::Graph;
use macaw_core::host::{self, HostModel, HostTasks};
use macaw_core::tensor_file::TensorFile;
use macaw_core::{Cpu, HostBatch, MacawConfig, MacawModel, ModelLayout};

/// FNV-1a over 64-bit words.
struct Fnv(u64);

impl Fnv {
    fn new() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
    fn word(&mut self, w: u64) {
        for b in w.to_le_bytes() {
            self.0 ^= b as u64;
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    fn f32s(&mut self, v: &[f32]) {
        self.word(v.len() as u64);
        v.iter().for_each(|x| self.word(x.to_bits() as u64));
    }
    fn f64s(&mut self, v: &[f64]) {
        self.word(v.len() as u64);
        v.iter().for_each(|x| self.word(x.to_bits()));
    }
}

/// Values of either precision, as their bits.
trait Bits: host::kernels::Real {
    fn hash(h: &mut Fnv, v: &[Self]);
}
impl Bits for f32 {
    fn hash(h: &mut Fnv, v: &[f32]) {
        h.f32s(v)
    }
}
impl Bits for f64 {
    fn hash(h: &mut Fnv, v: &[f64]) {
        h.f64s(v)
    }
}

fn meta_lines<R: Bits>(
    label: &str,
    layout: &ModelLayout,
    config: &MacawConfig,
    params: &[Vec<R>],
    inner: &HostTasks<R>,
    outer: &HostTasks<R>,
) {
    let terms = |h: &mut Fnv, objective: f64, parts: [&[f64]; 4], finite: bool| {
        h.f64s(&[objective]);
        parts.iter().for_each(|p| h.f64s(p));
        h.word(finite as u64);
    };
    let r = host::meta_gradient(layout, config, params, inner, outer);
    let mut h = Fnv::new();
    let parts = [
        &r.value_inner[..],
        &r.policy_inner,
        &r.value_outer,
        &r.policy_outer,
    ];
    terms(&mut h, r.objective, parts, r.grads_finite);
    let losses = h.0;
    r.grads.iter().for_each(|g| R::hash(&mut h, g));
    println!(
        "{label} meta_gradient: objective {:.9e} losses {losses:016x} all {:016x}",
        r.objective, h.0
    );
    let f = host::meta_gradient_factored(layout, config, params, inner, outer, None);
    let mut h = Fnv::new();
    let parts = [
        &f.value_inner[..],
        &f.policy_inner,
        &f.value_outer,
        &f.policy_outer,
    ];
    terms(&mut h, f.objective, parts, f.grads_finite);
    let losses = h.0;
    let kinds: String = f
        .grads
        .iter()
        .map(|g| match g {
            host::TensorGrad::Dense(_) => 'd',
            host::TensorGrad::Factored(_) => 'f',
        })
        .collect();
    f.grads
        .into_iter()
        .for_each(|g| R::hash(&mut h, &g.into_dense()));
    println!(
        "{label} meta_gradient_factored: objective {:.9e} losses {losses:016x} all {:016x} \
         [{kinds}]",
        f.objective, h.0
    );
}

fn adapt_line(
    label: &str,
    layout: &ModelLayout,
    config: &MacawConfig,
    params: &[Vec<f32>],
    b: &HostBatch,
) {
    let model = HostModel::new(layout.clone(), config.clone(), params.to_vec());
    let a = model.adapt(b).expect("adaptation");
    let mut h = Fnv::new();
    a.value.iter().for_each(|v| h.f32s(v));
    let value = h.0;
    a.policy.iter().for_each(|v| h.f32s(v));
    let mut m = Fnv::new();
    model.meta_policy().iter().for_each(|v| m.f32s(v));
    println!(
        "{label} adapt: value {value:016x} all {:016x} meta_policy {:016x}",
        h.0, m.0
    );
}

/// Adaptation on a graph without gradients, step by step (with the last head step), W^wt
/// read by rows or (`blocks`) by blocks of columns.
fn graph_line(
    label: &str,
    layout: &ModelLayout,
    config: &MacawConfig,
    params: &[Vec<f32>],
    tasks: &HostTasks<f32>,
    blocks: bool,
) {
    let column_blocks = host::column_blocks::of_model(layout, params);
    let mut g = Graph::new(layout, config, params, false);
    if blocks {
        g = g.with_column_blocks(&column_blocks);
    }
    let b = g.batch(tasks);
    let v0 = g.initial_mlp(&layout.value, None);
    let (v1, value_losses) = g.adapt_value(&v0, &b);
    let value = g.thetas(&v1, false);
    let adv = g.advantages(&value, &b);
    let body0 = g.initial_mlp(&layout.policy, None);
    let head0 = layout.head.as_ref().map(|h| g.initial_mlp(h, None));
    let mut adv = Advantage::Ready(adv);
    let (body1, head1, policy_losses) = g.adapt_policy(&body0, head0.as_ref(), &mut adv, &b, true);
    let mut h = Fnv::new();
    let mut nodes = value;
    nodes.extend(value_losses);
    nodes.extend(body1.layers.iter().map(|l| l.theta));
    nodes.extend(head1.iter().flat_map(|m| m.layers.iter().map(|l| l.theta)));
    nodes.extend(policy_losses);
    nodes.iter().for_each(|&v| h.f32s(g.tape.value(v)));
    println!("{label} graph adaptation (blocks {blocks}): {:016x}", h.0);
}

fn probe(label: &str, model: &MacawModel<Cpu>, batches: &[HostBatch]) {
    let (layout, config) = (&model.layout, model.config());
    let params = model.params.to_host();
    // One task (inner: task 15's batch, outer: the next one), and two tasks.
    let one_in = HostTasks::from_batches(&batches[0..1]).expect("batch");
    let one_out = HostTasks::from_batches(&batches[1..2]).expect("batch");
    let two_in = HostTasks::from_batches(&batches[0..2]).expect("batches");
    let two_out = HostTasks::from_batches(&batches[2..4]).expect("batches");
    meta_lines(
        &format!("{label} f32 T=1"),
        layout,
        config,
        &params,
        &one_in,
        &one_out,
    );
    meta_lines(
        &format!("{label} f32 T=2"),
        layout,
        config,
        &params,
        &two_in,
        &two_out,
    );
    let p64: Vec<Vec<f64>> = params
        .iter()
        .map(|p| p.iter().map(|&x| x as f64).collect())
        .collect();
    meta_lines(
        &format!("{label} f64 T=2"),
        layout,
        config,
        &p64,
        &two_in.convert(),
        &two_out.convert(),
    );
    graph_line(
        &format!("{label} T=1"),
        layout,
        config,
        &params,
        &one_in,
        false,
    );
    graph_line(
        &format!("{label} T=1"),
        layout,
        config,
        &params,
        &one_in,
        true,
    );
    graph_line(
        &format!("{label} T=2"),
        layout,
        config,
        &params,
        &two_in,
        false,
    );
    for (i, b) in batches.iter().take(2).enumerate() {
        adapt_line(&format!("{label} batch {i}"), layout, config, &params, b);
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let arg = std::env::args().nth(1);
    let name = arg.as_deref().unwrap_or("models/cheetah-vel");
    let dir = match &arg {
        Some(d) => PathBuf::from(d),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models/cheetah-vel"),
    };
    let device = Default::default();
    let model = macaw_core::model_file::from_bytes::<Cpu>(
        &std::fs::read(dir.join("model.safetensors"))?,
        &device,
    )?;
    let (o, a) = (model.info.obs_dim, model.info.act_dim);
    let batches = [15, 2, 7, 23]
        .iter()
        .map(|t| {
            let path = dir.join("batches").join(format!("task-{t}.safetensors"));
            let f = TensorFile::from_bytes(&std::fs::read(&path)?)?;
            Ok(read_batch_file(&f, 0, o, a)?)
        })
        .collect::<Result<Vec<_>, Box<dyn std::error::Error>>>()?;
    println!(
        "model {name} ({} train steps), batches of {} transitions",
        model.info.train_steps, batches[0].len
    );
    probe("committed", &model, &batches);

    // Other configurations, freshly initialised at the same sizes.
    let base = model.config().clone();
    let mut first_order = base.clone();
    first_order.outer.meta_gradient = MetaGradient::FirstOrder;
    let mut two_steps = base.clone();
    two_steps.inner.steps = 2;
    let mut fo_two = first_order.clone();
    fo_two.inner.steps = 2;
    let mut plain = base.clone();
    plain.net.layer_kind = LayerKind::Plain;
    plain.inner.steps = 2;
    let mut ml = base.clone();
    ml.loss.policy_loss = PolicyLoss::MaximumLikelihood;
    ml.net.advantage_head = false;
    for (label, config) in [
        ("first-order", first_order),
        ("two-steps", two_steps),
        ("first-order-two-steps", fo_two),
        ("plain-two-steps", plain),
        ("ml-no-head", ml),
    ] {
        let m = MacawModel::<Cpu>::init("probe", o, a, config, 3, &device)?;
        probe(label, &m, &batches);
    }
    Ok(())
}
