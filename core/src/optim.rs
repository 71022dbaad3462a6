//! Adam with one learning rate per tensor (MACAW uses three groups). burn's optimisers work on
//! `Module`s with one learning rate per call; ours are a flat parameter list, so the update is
//! written here, with PyTorch's formula and defaults.

use burn::tensor::backend::Backend;
use burn::tensor::Tensor;

use crate::config::AdamConfig;
use crate::params::Params;

/// Adam's moments and step count.
#[derive(Clone, Debug)]
pub struct Adam<B: Backend> {
    /// Learning rate of each tensor.
    pub lrs: Vec<f64>,
    /// Constants.
    pub config: AdamConfig,
    /// Steps taken.
    pub step: u64,
    /// First moments.
    pub m: Params<B>,
    /// Second moments.
    pub v: Params<B>,
}

impl<B: Backend> Adam<B> {
    /// Zero moments for these parameters.
    pub fn new(params: &Params<B>, lrs: Vec<f64>, config: AdamConfig) -> Self {
        let zeros = Params {
            tensors: params.tensors.iter().map(|t| t.zeros_like()).collect(),
        };
        Self {
            lrs,
            config,
            step: 0,
            m: zeros.clone(),
            v: zeros,
        }
    }

    /// One update: returns the new parameters and advances the moments.
    pub fn update(&mut self, params: &Params<B>, grads: &Params<B>) -> Params<B> {
        self.step += 1;
        let (b1, b2, eps) = (self.config.beta1, self.config.beta2, self.config.eps);
        let bias1 = 1.0 - b1.powi(self.step as i32);
        let bias2_sqrt = (1.0 - b2.powi(self.step as i32)).sqrt();
        let mut out = Vec::with_capacity(params.tensors.len());
        for i in 0..params.tensors.len() {
            let g = grads.tensors[i].clone();
            let m = self.m.tensors[i].clone().mul_scalar(b1) + g.clone().mul_scalar(1.0 - b1);
            let v =
                self.v.tensors[i].clone().mul_scalar(b2) + g.powi_scalar(2).mul_scalar(1.0 - b2);
            let p = params.tensors[i].clone();
            let lr = self.lrs[i];
            let new: Tensor<B, 2> = if lr == 0.0 {
                p
            } else {
                let denom = v.clone().sqrt().div_scalar(bias2_sqrt).add_scalar(eps);
                p - (m.clone() / denom).mul_scalar(lr / bias1)
            };
            self.m.tensors[i] = m;
            self.v.tensors[i] = v;
            out.push(new);
        }
        Params { tensors: out }
    }
}
