//! The networks of the collectors (SAC and TD3): plain ReLU MLPs on burn's `Linear`, host-side
//! initialisation from the collector's own generator (so a run is a function of its seed, not
//! of the backend's global generator), Polyak averaging and host <-> tensor helpers.

use burn::module::{Module, Param};
use burn::nn::Linear;
use burn::record::{BinBytesRecorder, FullPrecisionSettings, Recorder};
use burn::tensor::activation::relu;
use burn::tensor::backend::Backend;
use burn::tensor::{Tensor, TensorData};
use rand::Rng;

use super::DataError;

/// A ReLU MLP: `widths[0] -> widths[1] -> ... -> widths[last]`, ReLU between layers, none on
/// the output.
#[derive(Module, Debug)]
pub struct Mlp<B: Backend> {
    pub layers: Vec<Linear<B>>,
}

impl<B: Backend> Mlp<B> {
    /// PyTorch's default `nn.Linear` initialisation: weights and biases
    /// U(-1/sqrt(fan_in), 1/sqrt(fan_in)), drawn from `rng`.
    pub fn new(widths: &[usize], rng: &mut impl Rng, device: &B::Device) -> Self {
        let layers = widths
            .windows(2)
            .map(|w| {
                let (d_in, d_out) = (w[0], w[1]);
                let bound = 1.0 / (d_in as f32).sqrt();
                let mut draw = |n: usize| -> Vec<f32> {
                    (0..n).map(|_| rng.random_range(-bound..bound)).collect()
                };
                let weight = draw(d_in * d_out);
                let bias = draw(d_out);
                Linear {
                    weight: Param::from_tensor(Tensor::from_data(
                        TensorData::new(weight, [d_in, d_out]),
                        device,
                    )),
                    bias: Some(Param::from_tensor(Tensor::from_data(
                        TensorData::new(bias, [d_out]),
                        device,
                    ))),
                }
            })
            .collect();
        Self { layers }
    }

    pub fn forward(&self, mut x: Tensor<B, 2>) -> Tensor<B, 2> {
        let last = self.layers.len() - 1;
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(x);
            if i < last {
                x = relu(x);
            }
        }
        x
    }

    /// `self <- (1 - tau) self + tau source`, parameter by parameter (ids kept).
    pub fn polyak(self, source: &Mlp<B>, tau: f64) -> Self {
        let layers = self
            .layers
            .into_iter()
            .zip(&source.layers)
            .map(|(t, s)| {
                let sw = s.weight.val();
                let weight = t
                    .weight
                    .map(|w| w.mul_scalar(1.0 - tau) + sw.mul_scalar(tau));
                let bias = match (t.bias, &s.bias) {
                    (Some(tb), Some(sb)) => {
                        let sb = sb.val();
                        Some(tb.map(|b| b.mul_scalar(1.0 - tau) + sb.mul_scalar(tau)))
                    }
                    (b, _) => b,
                };
                Linear { weight, bias }
            })
            .collect();
        Self { layers }
    }

    /// The layers in host memory: `(d_in, d_out, W row-major d_in x d_out, b)`.
    pub fn host_layers(&self) -> Vec<HostLayer> {
        self.layers
            .iter()
            .map(|l| {
                let [d_in, d_out] = l.weight.dims();
                let b = l
                    .bias
                    .as_ref()
                    .map_or(vec![0.0; d_out], |b| to_vec(b.val()));
                (d_in, d_out, to_vec(l.weight.val()), b)
            })
            .collect()
    }

    /// An MLP with the weights of [`Mlp::host_layers`].
    pub fn from_host_layers(layers: &[HostLayer], device: &B::Device) -> Self {
        let layers = layers
            .iter()
            .map(|(d_in, d_out, w, b)| Linear {
                weight: Param::from_tensor(Tensor::from_data(
                    TensorData::new(w.clone(), [*d_in, *d_out]),
                    device,
                )),
                bias: Some(Param::from_tensor(Tensor::from_data(
                    TensorData::new(b.clone(), [*d_out]),
                    device,
                ))),
            })
            .collect();
        Self { layers }
    }

    /// All parameter values, layer by layer (weight then bias), for tests and checks.
    pub fn flat_params(&self) -> Vec<f32> {
        let mut out = Vec::new();
        for l in &self.layers {
            out.extend(to_vec(l.weight.val()));
            if let Some(b) = &l.bias {
                out.extend(to_vec(b.val()));
            }
        }
        out
    }
}

/// softplus(x) = ln(1 + e^x) in the form that cannot overflow, max(x, 0) + ln(1 + e^-|x|)
/// (burn's `softplus` computes e^x and gives infinity above x = 88 in f32).
pub fn softplus<B: Backend, const D: usize>(x: Tensor<B, D>) -> Tensor<B, D> {
    x.clone().clamp_min(0.0) + x.abs().neg().exp().add_scalar(1.0).log()
}

/// One dense layer in host memory: `(d_in, d_out, W row-major d_in x d_out, b)`.
pub type HostLayer = (usize, usize, Vec<f32>, Vec<f32>);

/// A `[rows, cols]` tensor from row-major host values.
pub fn tensor2<B: Backend>(data: Vec<f32>, cols: usize, device: &B::Device) -> Tensor<B, 2> {
    let rows = data.len() / cols.max(1);
    Tensor::from_data(TensorData::new(data, [rows, cols]), device)
}

/// Host values of a tensor.
pub fn to_vec<B: Backend, const D: usize>(t: Tensor<B, D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .to_vec::<f32>()
        .expect("f32 tensor data")
}

/// A module's parameters (with their ids) as bytes.
pub fn module_bytes<B: Backend, M: Module<B>>(m: &M) -> Result<Vec<u8>, DataError> {
    BinBytesRecorder::<FullPrecisionSettings>::default()
        .record(m.clone().into_record(), ())
        .map_err(|e| DataError::Checkpoint(format!("recording a network: {e}")))
}

/// Loads parameters written by [`module_bytes`] into a module of the same structure.
pub fn load_module<B: Backend, M: Module<B>>(
    m: M,
    bytes: &[u8],
    device: &B::Device,
) -> Result<M, DataError> {
    let record = BinBytesRecorder::<FullPrecisionSettings>::default()
        .load(bytes.to_vec(), device)
        .map_err(|e| DataError::Checkpoint(format!("loading a network: {e}")))?;
    Ok(m.load_record(record))
}

/// Any burn record (an optimiser state) as bytes.
pub fn record_bytes<B: Backend, R: burn::record::Record<B>>(r: R) -> Result<Vec<u8>, DataError> {
    BinBytesRecorder::<FullPrecisionSettings>::default()
        .record(r, ())
        .map_err(|e| DataError::Checkpoint(format!("recording optimiser state: {e}")))
}

/// The inverse of [`record_bytes`].
pub fn load_record<B: Backend, R: burn::record::Record<B>>(
    bytes: &[u8],
    device: &B::Device,
) -> Result<R, DataError> {
    BinBytesRecorder::<FullPrecisionSettings>::default()
        .load(bytes.to_vec(), device)
        .map_err(|e| DataError::Checkpoint(format!("loading optimiser state: {e}")))
}

/// Layer widths `input -> hidden... -> output` of an MLP.
pub fn widths(input: usize, hidden: &[usize], output: usize) -> Vec<usize> {
    [input]
        .into_iter()
        .chain(hidden.iter().copied())
        .chain([output])
        .collect()
}

/// Adam as both agents use it: burn's defaults with PyTorch's epsilon 1e-8.
pub fn adam() -> burn::optim::AdamConfig {
    burn::optim::AdamConfig::new().with_epsilon(1e-8)
}
