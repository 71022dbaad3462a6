//! The graph the host engine computes on: a [`Tape`] with the model's parameters as leaves
//! (created when first read), and the layout and configuration every part reads. Where burn
//! has `Params` and functions of it, the host engine has this one struct, and its methods are
//! in the files of their concepts, each the twin of a burn file: [`super::layers`],
//! [`super::nets`], [`super::losses`], [`super::adapt`], and [`super::batch`] for a batch's
//! constants.

use super::column_blocks::ColumnBlocks;
use super::kernels::Real;
use super::tape::{Arr, Tape, Var};
use crate::config::MacawConfig;
use crate::layout::ModelLayout;

/// A tape with the model's parameters as leaves (created when first read).
pub struct Graph<'a, R: Real> {
    /// The tape.
    pub tape: Tape<'a, R>,
    /// Layout of the model.
    pub layout: &'a ModelLayout,
    /// Configuration.
    pub config: &'a MacawConfig,
    params: &'a [Vec<R>],
    /// W^wt by blocks of columns, where given ([`Graph::with_column_blocks`]).
    pub(super) column_blocks: Option<&'a [Option<ColumnBlocks<R>>]>,
    leaves: Vec<Option<Var>>,
    /// Whether the parameters are differentiable leaves.
    pub(super) grad: bool,
    /// Whether adaptation's policy steps read the advantages before their backward pass
    /// ([`Graph::with_advantages_first`]).
    pub(super) advantages_first: bool,
}

impl<'a, R: Real> Graph<'a, R> {
    /// A graph over these parameters (layout order); `grad` makes them differentiable leaves.
    pub fn new(
        layout: &'a ModelLayout,
        config: &'a MacawConfig,
        params: &'a [Vec<R>],
        grad: bool,
    ) -> Self {
        Self {
            tape: Tape::new(),
            layout,
            config,
            params,
            column_blocks: None,
            leaves: vec![None; layout.tensors.len()],
            grad,
            advantages_first: false,
        }
    }

    /// The graph with the policy's inner gradient on a graph without gradients computed after
    /// the advantages (`true`): one backward pass through the body with the head's gradient
    /// added where it enters, instead of two passes, each scaled row by row once the
    /// advantages come (`false`, the default). The same gradient up to rounding; the first
    /// form is for one thread, where nothing can run while the advantages are computed.
    pub fn with_advantages_first(mut self, first: bool) -> Self {
        self.advantages_first = first;
        self
    }

    /// The graph with W^wt also by blocks of columns (indexed like the parameters; `None`
    /// where a tensor has none), for the first step of a weight-transform layer on a graph
    /// without gradients (`direct::step_values`).
    pub fn with_column_blocks(mut self, blocks: &'a [Option<ColumnBlocks<R>>]) -> Self {
        assert_eq!(
            blocks.len(),
            self.params.len(),
            "one entry per parameter tensor"
        );
        self.column_blocks = Some(blocks);
        self
    }

    /// The leaf of parameter tensor `i` (`[1, rows, cols]`).
    pub fn param(&mut self, i: usize) -> Var {
        if let Some(v) = self.leaves[i] {
            return v;
        }
        let [r, c] = self.layout.tensors[i].shape;
        let v = self
            .tape
            .leaf(Arr::borrowed([1, r, c], &self.params[i]), self.grad);
        self.leaves[i] = Some(v);
        v
    }

    /// The parameter leaves that were read, by layout index.
    pub fn leaves(&self) -> &[Option<Var>] {
        &self.leaves
    }

    /// A constant `[1, 1, 1]`.
    pub(super) fn scalar(&mut self, v: f64) -> Var {
        self.tape.constant([1, 1, 1], vec![R::from_f64(v)])
    }

    /// Whether the configuration asks for the first-order meta-gradient.
    pub(super) fn first_order(&self) -> bool {
        self.config.outer.meta_gradient == crate::config::MetaGradient::FirstOrder
    }

    /// The dot products of corresponding rows of `a` and `b`: `[T, R, 1]`.
    pub(super) fn row_dot(&mut self, a: Var, b: Var) -> Var {
        let m = self.tape.mul(a, b);
        self.tape.sum_last(m)
    }
}
