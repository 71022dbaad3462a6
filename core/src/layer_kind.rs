//! The layer kinds and, per kind, the one definition of its tensors: their names, shapes,
//! initialisers and the width of the `.step` tensor, in file order. Everything that sizes a
//! layer derives from [`LayerKind::tensors`]: the layout ([`crate::layout::ModelLayout`]),
//! the size check before anything is allocated ([`crate::model::checked_size`]) and the
//! plain parameter count ([`crate::layout::plain_mlp_params`]). The paper's count of a
//! weight-transform model ([`LayerKind::paper_count`], read by
//! [`crate::fewshot::FewShotConfig::paper_param_count`]) and the configuration numbers a kind
//! reads ([`LayerKind::validate`], from [`crate::config::NetConfig::validate`]) sit beside it.
//!
//! How a layer of a kind steps and mixes is each engine's own (burn tensors in
//! [`crate::layers`], tape variables in `host/layers.rs`): there each engine's `KindState`
//! has one variant per [`LayerKind`], made from it by `LayerState::initial` and
//! `Graph::initial_layer` (a `match` on [`LayerKind`]), and `step` and `mix` match on that
//! state. A new kind is a new variant here; the compiler then points at every match on it.

use serde::{Deserialize, Serialize};

use crate::config::{check_count, NetConfig, MAX_WIDTH};
use crate::error::MacawError;
use crate::layout::Init;

/// How a layer turns its parameters into a weight matrix and a bias.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LayerKind {
    /// theta = W^wt z + b^wt, reshaped into W* and b* (the paper's appendix B).
    WeightTransform,
    /// An ordinary fully connected layer (the ablation without weight transform).
    Plain,
}

/// Which of a layer's tensors a [`KindTensor`] is; its name is the layer's prefix and
/// [`Role::suffix`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Role {
    /// z (`[1, c]`), weight-transform layers only.
    Z,
    /// W^wt (`[P, c]`) or the plain weight (`[d_in, d_out]`).
    W,
    /// b^wt (`[1, P]`) or the plain bias (`[1, d_out]`).
    B,
    /// The raw step sizes of the layer's other tensors, one each, in their order.
    Step,
}

impl Role {
    /// The last part of the tensor's name (`value.0.z`).
    pub(crate) fn suffix(self) -> &'static str {
        match self {
            Role::Z => "z",
            Role::W => "w",
            Role::B => "b",
            Role::Step => "step",
        }
    }

    /// Whether the tensor is written to files as a vector (rank 1); every tensor but W is.
    pub(crate) fn is_vector(self) -> bool {
        self != Role::W
    }
}

/// One tensor of a layer, before the layout names it and gives it a place and a group (the
/// step sizes are the adaptation group's, the rest their network's).
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct KindTensor {
    /// What the tensor is.
    pub(crate) role: Role,
    /// Shape used in computation (vectors are `[1, n]`), in u64 so that absurd sizes from a
    /// file are caught before they overflow.
    pub(crate) shape: [u64; 2],
    /// Initialisation.
    pub(crate) init: Init,
}

impl KindTensor {
    /// Number of scalars, `None` on overflow.
    pub(crate) fn numel(&self) -> Option<u64> {
        self.shape[0].checked_mul(self.shape[1])
    }
}

impl LayerKind {
    /// The tensors of one `d_in -> d_out` layer of this kind, in file order, with P =
    /// d_in * d_out + d_out the size of its effective parameters theta = (W*, b*).
    /// `step_init_raw` is the raw initial value of its step sizes. `None` when a size
    /// overflows u64.
    pub(crate) fn tensors(
        self,
        net: &NetConfig,
        d_in: u64,
        d_out: u64,
        step_init_raw: f64,
    ) -> Option<Vec<KindTensor>> {
        let t = |role, shape, init| KindTensor { role, shape, init };
        let step = Init::Constant(step_init_raw);
        let p = d_in.checked_mul(d_out)?.checked_add(d_out)?;
        Some(match self {
            LayerKind::WeightTransform => {
                let c = net.latent_dim as u64;
                let r = Init::Uniform(net.wt_init_range);
                let z_std = net.z_init_scale / d_out as f64;
                vec![
                    t(Role::Z, [1, c], Init::Normal(z_std)),
                    t(Role::W, [p, c], r),
                    t(Role::B, [1, p], r),
                    // Step sizes of z, W^wt and b^wt.
                    t(Role::Step, [1, 3], step),
                ]
            }
            LayerKind::Plain => {
                // PyTorch's nn.Linear initialisation: U(-1/sqrt(d_in), 1/sqrt(d_in)).
                let r = Init::Uniform(1.0 / (d_in as f64).sqrt());
                vec![
                    t(Role::W, [d_in, d_out], r),
                    t(Role::B, [1, d_out], r),
                    // Step sizes of W and b.
                    t(Role::Step, [1, 2], step),
                ]
            }
        })
    }

    /// Number of scalars of one `d_in -> d_out` layer, step sizes included (the sum over
    /// [`LayerKind::tensors`]), or only its network's (`with_steps` false); `None` on
    /// overflow.
    pub(crate) fn scalars(
        self,
        net: &NetConfig,
        d_in: u64,
        d_out: u64,
        with_steps: bool,
    ) -> Option<u64> {
        self.tensors(net, d_in, d_out, 0.0)?
            .iter()
            .filter(|t| with_steps || t.role != Role::Step)
            .try_fold(0u64, |acc, t| acc.checked_add(t.numel()?))
    }

    /// A layer's parameter count as the paper states it: for weight-transform layers the
    /// transform of the weights alone, d_in * d_out * c (neither z, nor b^wt, nor the rows
    /// of W^wt that make the bias); for plain layers their tensors without the step sizes,
    /// weights and biases.
    pub(crate) fn paper_count(self, net: &NetConfig, d_in: usize, d_out: usize) -> usize {
        match self {
            LayerKind::WeightTransform => d_in * d_out * net.latent_dim,
            LayerKind::Plain => {
                let n = self.scalars(net, d_in as u64, d_out as u64, false);
                n.and_then(|n| usize::try_from(n).ok())
                    .expect("a plain layer's size fits usize")
            }
        }
    }

    /// Checks the numbers of the network configuration that this kind reads (the part of
    /// [`NetConfig::validate`] that depends on the kind).
    pub(crate) fn validate(self, net: &NetConfig) -> Result<(), MacawError> {
        match self {
            LayerKind::WeightTransform => check_count("net.latent_dim", net.latent_dim, MAX_WIDTH),
            // A plain layer has no latent; a nonzero one must still be in range.
            LayerKind::Plain if net.latent_dim != 0 => {
                check_count("net.latent_dim", net.latent_dim, MAX_WIDTH)
            }
            LayerKind::Plain => Ok(()),
        }
    }
}
