//! Adaptation on the host engine: a model's parameters in host memory with W^wt z of every layer
//! computed once, so an adaptation is the forward and backward passes on the batch plus two
//! passes over each W^wt (as [`crate::adapt::adapt_from`] computes it), made block by block
//! from a copy of W^wt by columns where that is faster (so that W^wt is read from memory
//! once, see [`super::column_blocks`]).

use super::column_blocks::{self, ColumnBlocks};
use super::graph::{Advantage, Graph, HostTasks};
use super::parallel::{join, on_pool, receive};
use super::tape::Var;
use crate::batch::HostBatch;
use crate::config::{LayerKind, MacawConfig};
use crate::layout::{MlpSpec, ModelLayout};
use crate::MacawError;

/// A model prepared for repeated adaptation.
#[derive(Clone, Debug)]
pub struct HostModel {
    layout: ModelLayout,
    config: MacawConfig,
    params: Vec<Vec<f32>>,
    /// W^wt z per layer (empty for plain layers): value, policy body, head.
    wz: super::CachedWz<f32>,
    /// Every W^wt also by blocks of columns, by parameter index (where that makes the step
    /// faster: [`column_blocks::worthwhile`]; `None` elsewhere).
    column_blocks: Vec<Option<ColumnBlocks<f32>>>,
}

/// Adapted effective parameters theta = (W*, b*) of every layer, one task.
#[derive(Clone, Debug, PartialEq)]
pub struct AdaptedThetas {
    /// Value function, per layer.
    pub value: Vec<Vec<f32>>,
    /// Policy body, per layer.
    pub policy: Vec<Vec<f32>>,
}

fn layer_wz(
    layout: &ModelLayout,
    config: &MacawConfig,
    params: &[Vec<f32>],
    spec: &MlpSpec,
) -> Vec<Vec<f32>> {
    let mut g = Graph::new(layout, config, params, false);
    spec.layers
        .iter()
        .map(|l| match l.kind {
            LayerKind::WeightTransform => {
                let w = g.param(l.w);
                let z = g.param(l.z.expect("z"));
                let wz = g.tape.w_times_rows(w, z);
                g.tape.value(wz).to_vec()
            }
            LayerKind::Plain => Vec::new(),
        })
        .collect()
}

impl HostModel {
    /// Prepares a model (one pass over every W^wt, and where [`column_blocks::worthwhile`]
    /// a copy of every W^wt by blocks of columns).
    pub fn new(layout: ModelLayout, config: MacawConfig, params: Vec<Vec<f32>>) -> Self {
        let value = layer_wz(&layout, &config, &params, &layout.value);
        let policy = layer_wz(&layout, &config, &params, &layout.policy);
        let head = match &layout.head {
            Some(h) => layer_wz(&layout, &config, &params, h),
            None => Vec::new(),
        };
        let column_blocks = if column_blocks::worthwhile() {
            column_blocks::of_model(&layout, &params)
        } else {
            vec![None; params.len()]
        };
        Self {
            layout,
            config,
            params,
            wz: [value, policy, head],
            column_blocks,
        }
    }

    /// W^wt z of MLP `i` (value, policy body, head), per layer (empty for a plain layer).
    fn cached(&self, i: usize) -> Option<&[Vec<f32>]> {
        Some(&self.wz[i])
    }

    /// A graph without gradients over the model's parameters and column blocks.
    fn graph(&self) -> Graph<'_, f32> {
        Graph::new(&self.layout, &self.config, &self.params, false)
            .with_column_blocks(&self.column_blocks)
    }

    /// The meta-parameters' policy body thetas.
    pub fn meta_policy(&self) -> Vec<Vec<f32>> {
        let mut g = Graph::new(&self.layout, &self.config, &self.params, false);
        let body = g.initial_mlp(&self.layout.policy, self.cached(1));
        body.layers
            .iter()
            .map(|l| g.tape.value(l.theta).to_vec())
            .collect()
    }

    /// Adapts value function and policy on one task's batch (on the pool, so that its large
    /// kernels share the cores, see [`super::parallel`]). As in a meta-step, the value half
    /// and the policy half run on their own tapes, one core each: the policy half runs its
    /// forward passes and most of its backward pass while the value function adapts, then
    /// waits for the advantages (taking parts of the value half's work meanwhile). On one
    /// thread the value half runs first.
    pub fn adapt(&self, batch: &HostBatch) -> Result<AdaptedThetas, MacawError> {
        let tasks = HostTasks::from_batches(std::slice::from_ref(batch))?;
        let layout = &self.layout;
        let (send, recv) = std::sync::mpsc::sync_channel::<Vec<f32>>(1);
        let tasks = &tasks;
        let run_value = move || {
            let mut g = self.graph();
            let b = g.batch(tasks);
            let v0 = g.initial_mlp(&layout.value, self.cached(0));
            let (v1, _) = g.adapt_value(&v0, &b);
            let v1_thetas = g.thetas(&v1, false);
            let adv = g.advantages(&v1_thetas, &b);
            // A closed channel means the policy half ended early.
            let _ = send.send(g.tape.value(adv).to_vec());
            read(&g, &v1_thetas)
        };
        let run_policy = || {
            let mut g = self.graph();
            let b = g.batch(tasks);
            let body0 = g.initial_mlp(&layout.policy, self.cached(1));
            let head0 = layout
                .head
                .as_ref()
                .map(|h| g.initial_mlp(h, self.cached(2)));
            let receive = move || receive(&recv).expect("the value half sends advantages");
            let mut adv = Advantage::Later([tasks.tasks, tasks.len, 1], Box::new(receive));
            let (body1, _, _) = g.adapt_policy(&body0, head0.as_ref(), &mut adv, &b, false);
            let policy = body1.layers.iter().map(|l| l.theta).collect::<Vec<_>>();
            read(&g, &policy)
        };
        let (value, policy) = on_pool(|| join(run_value, run_policy));
        Ok(AdaptedThetas { value, policy })
    }
}

/// The values of some nodes of a tape.
fn read(g: &Graph<'_, f32>, vs: &[Var]) -> Vec<Vec<f32>> {
    vs.iter().map(|&v| g.tape.value(v).to_vec()).collect()
}
