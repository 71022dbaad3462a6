//! Cross-checking entry point: given a model file and a batch file, write the adapted
//! parameters of every task and the meta-gradient of every tensor, so that any other
//! implementation can be compared tensor by tensor.
//!
//! Either engine computes the same file: [`run_host`] the host engine ([`crate::host`], the
//! one that trains and adapts by default), [`run`] the tensor engine (burn's autodiff, on any
//! backend). Both compute in f32.
//!
//! Batch file (safetensors, f32): `inner.obs` `[T, N, obs]`, `inner.actions` `[T, N, act]`,
//! `inner.mc_return` `[T, N]`, `inner.terminal_obs` `[T, N, obs]`, `inner.terminal_discount`
//! `[T, N]`, and the same five under `outer.`.
//! Output file: `grad.<tensor>` (the tensor's file shape), `adapted.<tensor>` (`[T, ...]`) for
//! every adapted network tensor, `loss.value_inner`, `loss.policy_inner`, `loss.value_outer`,
//! `loss.policy_outer` (`[T]`) and `objective` (`[1]`).

use burn::tensor::backend::Backend;
use burn::tensor::{Tensor, TensorData};

use crate::adapt::{adapt, AdaptOptions, InitialStates};
use crate::backend::Cpu;
use crate::batch::TaskBatch;
use crate::error::MacawError;
use crate::host::{HostModel, HostTasks};
use crate::layout::{MlpSpec, ModelLayout};
use crate::meta::meta_gradient;
use crate::model::MacawModel;
use crate::model_file;
use crate::nets::MlpState;
use crate::params::Params;
use crate::tensor_file::TensorFile;

use crate::batch::BATCH_FIELDS as FIELDS;

fn host<B: Backend, const D: usize>(t: Tensor<B, D>) -> Vec<f32> {
    t.into_data().convert::<f32>().to_vec().expect("f32 data")
}

/// Writes inner and outer batches into a batch file.
pub fn batch_file<B: Backend>(inner: &TaskBatch<B>, outer: &TaskBatch<B>) -> TensorFile {
    let mut file = TensorFile::default();
    for (prefix, b) in [("inner", inner), ("outer", outer)] {
        let tensors = [
            &b.obs,
            &b.actions,
            &b.mc_return,
            &b.terminal_obs,
            &b.terminal_discount,
        ];
        for (field, t) in FIELDS.iter().zip(tensors) {
            let [tk, n, w] = t.dims();
            let shape = if w == 1 && (*field == "mc_return" || *field == "terminal_discount") {
                vec![tk, n]
            } else {
                vec![tk, n, w]
            };
            file.insert(format!("{prefix}.{field}"), shape, host(t.clone()));
        }
    }
    file
}

/// Reads inner and outer batches from a batch file, checking names, shapes (at least one
/// task of at least one transition) and values.
pub fn read_batch_file<B: Backend>(
    file: &TensorFile,
    obs_dim: usize,
    act_dim: usize,
    device: &B::Device,
) -> Result<(TaskBatch<B>, TaskBatch<B>), MacawError> {
    let mut out = Vec::new();
    for prefix in ["inner", "outer"] {
        let mut ts = Vec::new();
        let mut tn: Option<(usize, usize)> = None;
        for (field, width) in FIELDS.iter().zip([obs_dim, act_dim, 1, obs_dim, 1]) {
            let name = format!("{prefix}.{field}");
            let t = file
                .tensors
                .get(&name)
                .ok_or_else(|| MacawError::Data(format!("batch file has no tensor {name}")))?;
            let (tk, n) = match t.shape.as_slice() {
                [tk, n] if width == 1 => (*tk, *n),
                [tk, n, w] if *w == width => (*tk, *n),
                s => {
                    return Err(MacawError::Data(format!(
                        "{name} has shape {s:?}, expected [T, N, {width}]"
                    )))
                }
            };
            // An empty batch would reach the losses' means over zero rows (a panic) or the
            // meta-gradient with zero tasks; a file may declare either with no data at all.
            if tk == 0 || n == 0 {
                return Err(MacawError::Data(format!(
                    "{name} has shape {:?}: a batch needs at least one task and one transition",
                    t.shape
                )));
            }
            if *tn.get_or_insert((tk, n)) != (tk, n) {
                return Err(MacawError::Data(format!(
                    "{name} has shape {:?}, other {prefix} fields differ",
                    t.shape
                )));
            }
            if t.data.iter().any(|v| !v.is_finite()) {
                return Err(MacawError::Data(format!(
                    "{name} contains NaN or infinite values"
                )));
            }
            ts.push(Tensor::<B, 3>::from_data(
                TensorData::new(t.data.clone(), [tk, n, width]),
                device,
            ));
        }
        let mut it = ts.into_iter();
        let mut next = || it.next().expect("five fields");
        out.push(TaskBatch {
            obs: next(),
            actions: next(),
            mc_return: next(),
            terminal_obs: next(),
            terminal_discount: next(),
        });
    }
    let outer = out.pop().expect("outer");
    let inner = out.pop().expect("inner");
    if inner.tasks() != outer.tasks() {
        return Err(MacawError::Data(
            "inner and outer batches have different task counts".into(),
        ));
    }
    Ok((inner, outer))
}

fn push_adapted<B: Backend>(
    file: &mut TensorFile,
    layout: &ModelLayout,
    spec: &MlpSpec,
    state: &MlpState<B>,
    params: &Params<B>,
    tasks: usize,
) {
    for (l, s) in spec.layers.iter().zip(&state.layers) {
        for (role, t) in s.raw(l, params, tasks) {
            let idx = match role {
                "z" => l.z.expect("z"),
                "w" => l.w,
                _ => l.b,
            };
            insert_adapted(file, layout, idx, tasks, host(t));
        }
    }
}

/// Writes task-by-task values `[T, ...]` of parameter `idx` as `adapted.<name>`.
fn insert_adapted(
    file: &mut TensorFile,
    layout: &ModelLayout,
    idx: usize,
    tasks: usize,
    values: Vec<f32>,
) {
    let spec = &layout.tensors[idx];
    let mut shape = vec![tasks];
    shape.extend(&spec.file_shape);
    file.insert(format!("adapted.{}", spec.name), shape, values);
}

/// Writes the meta-gradient (`grad.<name>`, in layout order), the four losses per task
/// (`loss.*`, `[T]`) and the objective: what both engines write besides the adapted tensors.
fn insert_gradient_and_losses(
    file: &mut TensorFile,
    layout: &ModelLayout,
    grads: impl IntoIterator<Item = Vec<f32>>,
    tasks: usize,
    [value_inner, policy_inner, value_outer, policy_outer]: [Vec<f32>; 4],
    objective: f64,
) {
    for (spec, g) in layout.tensors.iter().zip(grads) {
        file.insert(format!("grad.{}", spec.name), spec.file_shape.clone(), g);
    }
    for (name, v) in [
        ("value_inner", value_inner),
        ("policy_inner", policy_inner),
        ("value_outer", value_outer),
        ("policy_outer", policy_outer),
    ] {
        file.insert(format!("loss.{name}"), vec![tasks], v);
    }
    file.insert("objective", vec![1], vec![objective as f32]);
}

/// A conformance run's model and its inner and outer batches.
type Inputs<B> = (MacawModel<B>, TaskBatch<B>, TaskBatch<B>);

/// The model and the inner and outer batches of a conformance run, read and checked.
fn read_inputs<B: Backend>(
    model_bytes: &[u8],
    batch_bytes: &[u8],
    device: &B::Device,
) -> Result<Inputs<B>, MacawError> {
    let model = model_file::from_bytes::<B>(model_bytes, device)?;
    let batch = TensorFile::from_bytes(batch_bytes)
        .map_err(|e| MacawError::Data(format!("batch file: {e}")))?;
    let (inner, outer) =
        read_batch_file::<B>(&batch, model.info.obs_dim, model.info.act_dim, device)?;
    Ok((model, inner, outer))
}

/// Runs the conformance computation on file contents with the tensor engine (burn's autodiff
/// on backend `B`) and returns the output file's bytes.
pub fn run<B: Backend>(
    model_bytes: &[u8],
    batch_bytes: &[u8],
    device: &B::Device,
) -> Result<Vec<u8>, MacawError> {
    let (model, inner, outer) = read_inputs::<B>(model_bytes, batch_bytes, device)?;
    let (layout, config) = (&model.layout, model.config());
    let (objective, terms, grads) = meta_gradient(layout, config, &model.params, &inner, &outer);
    let tasks = inner.tasks();
    let mut file = TensorFile::default();
    insert_gradient_and_losses(
        &mut file,
        layout,
        grads.tensors.into_iter().map(host),
        tasks,
        [
            terms.value_inner,
            terms.policy_inner,
            terms.value_outer,
            terms.policy_outer,
        ]
        .map(host),
        objective,
    );
    let initial = InitialStates::new(layout, &model.params);
    let options = AdaptOptions {
        first_order: false,
        adapt_head: true,
    };
    let adapted = adapt(layout, config, &model.params, &initial, &inner, options);
    push_adapted(
        &mut file,
        layout,
        &layout.value,
        &adapted.value,
        &model.params,
        tasks,
    );
    push_adapted(
        &mut file,
        layout,
        &layout.policy,
        &adapted.policy.body,
        &model.params,
        tasks,
    );
    if let (Some(spec), Some(state)) = (&layout.head, &adapted.policy.head) {
        push_adapted(&mut file, layout, spec, state, &model.params, tasks);
    }
    Ok(file.to_bytes())
}

/// Runs the conformance computation on file contents with the host engine ([`crate::host`]:
/// [`crate::host::meta_gradient`] and [`crate::host::HostModel`]'s adaptation, f32) and
/// returns the output file's bytes: the same tensors, shapes and meaning as [`run`] writes.
pub fn run_host(model_bytes: &[u8], batch_bytes: &[u8]) -> Result<Vec<u8>, MacawError> {
    let (model, inner, outer) = read_inputs::<Cpu>(model_bytes, batch_bytes, &Default::default())?;
    let (inner, outer) = (
        HostTasks::from_task_batch(&inner),
        HostTasks::from_task_batch(&outer),
    );
    let (layout, config) = (&model.layout, model.config());
    let params = model.params.to_host();
    let r = crate::host::meta_gradient(layout, config, &params, &inner, &outer);
    let tasks = inner.tasks;
    let f32s = |v: Vec<f64>| v.into_iter().map(|x| x as f32).collect::<Vec<f32>>();
    let mut file = TensorFile::default();
    insert_gradient_and_losses(
        &mut file,
        layout,
        r.grads,
        tasks,
        [r.value_inner, r.policy_inner, r.value_outer, r.policy_outer].map(f32s),
        r.objective,
    );
    let adapted = HostModel::new(layout.clone(), config.clone(), params).adapt_raw(&inner);
    for (idx, values) in adapted {
        insert_adapted(&mut file, layout, idx, tasks, values);
    }
    Ok(file.to_bytes())
}
