//! A flat list of parameter tensors, one per [`crate::layout::TensorSpec`].

use burn::tensor::backend::{AutodiffBackend, Backend};
use burn::tensor::{Tensor, TensorData};
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};

use crate::layout::{Init, ModelLayout};

/// The tensors of a model in layout order. Cloning is cheap (tensors are reference counted).
#[derive(Clone, Debug)]
pub struct Params<B: Backend> {
    /// One tensor per layout entry, each of the layout's (rank 2) shape.
    pub tensors: Vec<Tensor<B, 2>>,
}

impl<B: Backend> Params<B> {
    /// Draws a fresh parameter set from the layout's initialisers with a seeded generator
    /// (the same numbers on every backend and platform).
    pub fn init(layout: &ModelLayout, seed: u64, device: &B::Device) -> Self {
        Self::init_specs(&layout.tensors, seed, device)
    }

    /// [`Params::init`] for any list of tensor specifications.
    pub fn init_specs(specs: &[crate::layout::TensorSpec], seed: u64, device: &B::Device) -> Self {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let tensors = specs
            .iter()
            .map(|spec| {
                let n = spec.numel();
                let values: Vec<f32> = match spec.init {
                    Init::Uniform(r) => (0..n).map(|_| rng.random_range(-r..r) as f32).collect(),
                    Init::Normal(std) => {
                        let normal = Normal::new(0.0, std).expect("finite std");
                        (0..n).map(|_| normal.sample(&mut rng) as f32).collect()
                    }
                    Init::Constant(v) => vec![v as f32; n],
                };
                Tensor::from_data(TensorData::new(values, spec.shape), device)
            })
            .collect();
        Self { tensors }
    }

    /// Tensors from host values in layout order.
    pub fn from_host(layout: &ModelLayout, values: &[Vec<f32>], device: &B::Device) -> Self {
        let tensors = layout
            .tensors
            .iter()
            .zip(values)
            .map(|(spec, v)| Tensor::from_data(TensorData::new(v.clone(), spec.shape), device))
            .collect();
        Self { tensors }
    }

    /// Every value as f32, tensor by tensor.
    pub fn to_host(&self) -> Vec<Vec<f32>> {
        self.tensors
            .iter()
            .map(|t| t.to_data().convert::<f32>().into_vec().expect("f32 data"))
            .collect()
    }

    /// Every value as f32, tensor by tensor, consuming the tensors (no copy where a tensor
    /// is not shared).
    pub fn into_host(self) -> Vec<Vec<f32>> {
        self.tensors
            .into_iter()
            .map(|t| t.into_data().convert::<f32>().into_vec().expect("f32 data"))
            .collect()
    }

    /// Number of scalars.
    pub fn numel(&self) -> usize {
        self.tensors.iter().map(|t| t.shape().num_elements()).sum()
    }

    /// Builds `self + scale * direction`, tensor by tensor.
    pub fn add_scaled(&self, direction: &Params<B>, scale: f64) -> Self {
        let tensors = self
            .tensors
            .iter()
            .zip(&direction.tensors)
            .map(|(p, d)| p.clone() + d.clone().mul_scalar(scale))
            .collect();
        Self { tensors }
    }

    /// Sum over tensors of the element-wise product (a dot product of the flattened sets).
    pub fn dot(&self, other: &Params<B>) -> f64 {
        self.tensors
            .iter()
            .zip(&other.tensors)
            .map(|(a, b)| scalar((a.clone() * b.clone()).sum()))
            .sum()
    }

    /// Whether every value is finite.
    pub fn all_finite(&self) -> bool {
        self.tensors.iter().all(|t| {
            t.clone()
                .is_finite()
                .all()
                .into_data()
                .iter::<bool>()
                .next()
                .unwrap_or(false)
        })
    }
}

impl<B: AutodiffBackend> Params<B> {
    /// Leaves of a new graph for the values of `inner`.
    pub fn leaves(inner: &Params<B::InnerBackend>) -> Self {
        Params {
            tensors: inner
                .tensors
                .iter()
                .map(|t| Tensor::from_inner(t.clone()).require_grad())
                .collect(),
        }
    }

    /// The values without their graph.
    pub fn inner(&self) -> Params<B::InnerBackend> {
        Params {
            tensors: self.tensors.iter().map(|t| t.clone().inner()).collect(),
        }
    }

    /// Gradient of every tensor (zeros where the loss does not depend on it).
    pub fn grads(&self, grads: &B::Gradients) -> Params<B::InnerBackend> {
        let tensors = self
            .tensors
            .iter()
            .map(|t| {
                t.grad(grads)
                    .unwrap_or_else(|| t.clone().inner().zeros_like())
            })
            .collect();
        Params { tensors }
    }
}

/// The single value of a tensor as f64, at the tensor's own precision (`into_scalar` would
/// round through the backend's default element type, f32 on flex).
pub fn scalar<B: Backend, const D: usize>(t: Tensor<B, D>) -> f64 {
    t.into_data()
        .iter::<f64>()
        .next()
        .expect("tensor has one value")
}
