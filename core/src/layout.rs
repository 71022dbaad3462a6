//! The names, shapes and roles of every tensor of a MACAW model, derived from the configuration
//! and the environment's observation and action sizes. Parameters themselves live in a flat
//! list ([`crate::params::Params`]) indexed by this layout, so that optimisers, files and
//! finite-difference checks treat every tensor alike.

use crate::config::{LayerKind, NetConfig};
use crate::layer_kind::Role;

/// Which optimiser group (learning rate) a tensor belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Group {
    /// Value-function parameters.
    Value,
    /// Policy parameters (body and advantage head).
    Policy,
    /// Learned step sizes and the advantage-regression coefficient.
    Adaptation,
}

/// How a tensor is initialised.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Init {
    /// U(-r, r).
    Uniform(f64),
    /// N(0, std^2).
    Normal(f64),
    /// Every entry equal to the value.
    Constant(f64),
}

/// One tensor of the model.
#[derive(Clone, Debug, PartialEq)]
pub struct TensorSpec {
    /// Name in the model file, e.g. `policy.body.0.w`.
    pub name: String,
    /// Shape used in computation (always rank 2; vectors are `[1, n]`).
    pub shape: [usize; 2],
    /// Shape written to files (vectors are rank 1).
    pub file_shape: Vec<usize>,
    /// Optimiser group.
    pub group: Group,
    /// Initialisation.
    pub init: Init,
}

impl TensorSpec {
    /// Number of scalars.
    pub fn numel(&self) -> usize {
        self.shape[0] * self.shape[1]
    }
}

/// One layer: its sizes and where its tensors sit in the parameter list.
#[derive(Clone, Debug, PartialEq)]
pub struct LayerSpec {
    /// Layer type.
    pub kind: LayerKind,
    /// Input width.
    pub d_in: usize,
    /// Output width.
    pub d_out: usize,
    /// Index of z (`[1, c]`), weight-transform layers only.
    pub z: Option<usize>,
    /// Index of W^wt (`[P, c]`) or of the plain weight (`[d_in, d_out]`).
    pub w: usize,
    /// Index of b^wt (`[1, P]`) or of the plain bias (`[1, d_out]`).
    pub b: usize,
    /// Index of the raw step sizes of this layer (`[1, 3]`: z, W, b; or `[1, 2]`: W, b).
    pub step: usize,
}

impl LayerSpec {
    /// Size P = d_in * d_out + d_out of the layer's effective parameters theta = (W*, b*).
    pub(crate) fn theta_len(&self) -> usize {
        self.d_in * self.d_out + self.d_out
    }
}

/// A multilayer perceptron: ReLU between layers, none after the last.
#[derive(Clone, Debug, PartialEq)]
pub struct MlpSpec {
    /// Layers in order.
    pub layers: Vec<LayerSpec>,
}

impl MlpSpec {
    /// Output width.
    pub fn d_out(&self) -> usize {
        self.layers.last().map_or(0, |l| l.d_out)
    }
}

/// One of the model's MLPs, by name.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Net {
    /// The value function.
    Value,
    /// The policy body.
    Policy,
    /// The policy's advantage head.
    Head,
}

impl Net {
    /// Every MLP a model may have, in file order.
    pub(crate) const ALL: [Net; 3] = [Net::Value, Net::Policy, Net::Head];
}

/// Layout of a whole model: value function, policy body, optional advantage head.
#[derive(Clone, Debug, PartialEq)]
pub struct ModelLayout {
    /// Observation size.
    pub obs_dim: usize,
    /// Action size.
    pub act_dim: usize,
    /// Every tensor, in file order.
    pub tensors: Vec<TensorSpec>,
    /// Value function obs -> hidden -> 1.
    pub value: MlpSpec,
    /// Policy body obs -> hidden -> act (tanh applied to the output).
    pub policy: MlpSpec,
    /// Advantage head (last hidden pre-activation ++ action) -> head_hidden -> 1.
    pub head: Option<MlpSpec>,
    /// Index of the raw advantage-regression coefficient (`[1, 1]`), with the head only.
    pub adv_coef: Option<usize>,
}

struct Builder<'a> {
    net: &'a NetConfig,
    step_init_raw: f64,
    tensors: Vec<TensorSpec>,
}

impl Builder<'_> {
    fn push(
        &mut self,
        name: String,
        shape: [usize; 2],
        vector: bool,
        group: Group,
        init: Init,
    ) -> usize {
        let file_shape = if vector {
            vec![shape[1]]
        } else {
            shape.to_vec()
        };
        self.tensors.push(TensorSpec {
            name,
            shape,
            file_shape,
            group,
            init,
        });
        self.tensors.len() - 1
    }

    /// An MLP of the configured kind through `widths`: each layer's tensors as
    /// [`LayerKind::tensors`] defines them, named `{prefix}.{i}.{suffix}`.
    fn mlp(&mut self, prefix: &str, group: Group, widths: &[usize]) -> MlpSpec {
        let kind = self.net.layer_kind;
        let mut layers = Vec::new();
        for (i, pair) in widths.windows(2).enumerate() {
            let (d_in, d_out) = (pair[0], pair[1]);
            let tensors = kind
                .tensors(self.net, d_in as u64, d_out as u64, self.step_init_raw)
                .expect("a layer of these sizes overflows u64");
            let (mut z, mut w, mut b, mut step) = (None, None, None, None);
            for t in tensors {
                let shape = t
                    .shape
                    .map(|n| usize::try_from(n).expect("a tensor of this shape fits usize"));
                let group = if t.role == Role::Step {
                    Group::Adaptation
                } else {
                    group
                };
                let name = format!("{prefix}.{i}.{}", t.role.suffix());
                let at = self.push(name, shape, t.role.is_vector(), group, t.init);
                let slot = match t.role {
                    Role::Z => &mut z,
                    Role::W => &mut w,
                    Role::B => &mut b,
                    Role::Step => &mut step,
                };
                *slot = Some(at);
            }
            layers.push(LayerSpec {
                kind,
                d_in,
                d_out,
                z,
                w: w.expect("every layer kind has a weight tensor"),
                b: b.expect("every layer kind has a bias tensor"),
                step: step.expect("every layer kind has step sizes"),
            });
        }
        MlpSpec { layers }
    }
}

/// `ln(exp(x) - 1)`: the raw value whose softplus is `x`.
pub(crate) fn inverse_softplus(x: f64) -> f64 {
    x.exp_m1().ln()
}

impl ModelLayout {
    /// The layout for a network configuration and environment sizes. `step_size_inits` (of
    /// the value function, of the policy) and `adv_coef_init` are the initial values of
    /// softplus(raw) for the step sizes and for c; the raw values are initialised as their
    /// natural logarithms, as in the reference.
    pub fn new(
        net: &NetConfig,
        obs_dim: usize,
        act_dim: usize,
        step_size_inits: (f64, f64),
        adv_coef_init: f64,
    ) -> Self {
        let mut b = Builder {
            net,
            step_init_raw: step_size_inits.0.ln(),
            tensors: Vec::new(),
        };
        let mut value_widths = vec![obs_dim];
        value_widths.extend(&net.hidden);
        value_widths.push(1);
        let value = b.mlp("value", Group::Value, &value_widths);
        b.step_init_raw = step_size_inits.1.ln();
        let mut policy_widths = vec![obs_dim];
        policy_widths.extend(&net.hidden);
        policy_widths.push(act_dim);
        let policy = b.mlp("policy.body", Group::Policy, &policy_widths);
        let (head, adv_coef) = if net.advantage_head {
            let last_hidden = *net
                .hidden
                .last()
                .expect("validated: at least one hidden layer");
            let mut head_widths = vec![last_hidden + act_dim];
            head_widths.extend(&net.head_hidden);
            head_widths.push(1);
            let head = b.mlp("policy.head", Group::Policy, &head_widths);
            let c = b.push(
                "adv_coef".into(),
                [1, 1],
                true,
                Group::Adaptation,
                Init::Constant(adv_coef_init.ln()),
            );
            (Some(head), Some(c))
        } else {
            (None, None)
        };
        Self {
            obs_dim,
            act_dim,
            tensors: b.tensors,
            value,
            policy,
            head,
            adv_coef,
        }
    }

    /// Number of scalars in a group.
    pub fn count(&self, group: Group) -> usize {
        self.tensors
            .iter()
            .filter(|t| t.group == group)
            .map(TensorSpec::numel)
            .sum()
    }

    /// Number of scalars of the policy (body and head) without step sizes.
    pub fn policy_params(&self) -> usize {
        self.count(Group::Policy)
    }

    /// Number of scalars of the value function without step sizes.
    pub fn value_params(&self) -> usize {
        self.count(Group::Value)
    }

    /// The MLP `net`, `None` for a head the model does not have.
    pub(crate) fn mlp(&self, net: Net) -> Option<&MlpSpec> {
        match net {
            Net::Value => Some(&self.value),
            Net::Policy => Some(&self.policy),
            Net::Head => self.head.as_ref(),
        }
    }

    /// Position of a tensor by name.
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.tensors.iter().position(|t| t.name == name)
    }
}

/// One stand-alone MLP (e.g. a few-shot classifier): its tensors (names `{prefix}.{i}.*`,
/// group `Policy` for the weights, `Adaptation` for the step sizes, whose raw values start
/// at `step_raw_init`) and its layers.
pub(crate) fn single_mlp(
    net: &NetConfig,
    prefix: &str,
    widths: &[usize],
    step_raw_init: f64,
) -> (Vec<TensorSpec>, MlpSpec) {
    let mut b = Builder {
        net,
        step_init_raw: step_raw_init,
        tensors: Vec::new(),
    };
    let mlp = b.mlp(prefix, Group::Policy, widths);
    (b.tensors, mlp)
}

/// Number of parameters of a plain MLP with the given widths (weights and biases, as
/// [`LayerKind::Plain`]'s tensors define them; no step sizes).
pub fn plain_mlp_params(widths: &[usize]) -> usize {
    let net = NetConfig::default();
    widths
        .windows(2)
        .map(|p| LayerKind::Plain.paper_count(&net, p[0], p[1]))
        .sum()
}
