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

use super::RlError;

/// A ReLU MLP: `widths[0] -> widths[1] -> ... -> widths[last]`, ReLU between layers, none on
/// the output.
#[derive(Module, Debug)]
pub struct Mlp<B: Backend> {
    /// The affine layers, input first.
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

    /// Applies the layers to a batch `[n, widths[0]]`, giving `[n, widths[last]]`.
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
pub fn module_bytes<B: Backend, M: Module<B>>(m: &M) -> Result<Vec<u8>, RlError> {
    BinBytesRecorder::<FullPrecisionSettings>::default()
        .record(m.clone().into_record(), ())
        .map_err(|e| RlError::Checkpoint(format!("recording a network: {e}")))
}

/// Decodes record bytes as [`BinBytesRecorder`] writes them (bincode's standard
/// configuration), with errors instead of burn's panics and aborts: burn 0.21's
/// `BinBytesRecorder::load_item` unwraps bincode's error, and without a limit bincode
/// allocates whatever a length field says (a damaged length of a metadata string asked for
/// 5 * 10^18 bytes and aborted the process). The limit is at least 32 times the input's size,
/// far above what a record decodes to; inputs above 16 MiB (networks of millions of
/// parameters) are decoded without one, as before. Converting the decoded tensors may still
/// panic inside burn on inconsistent contents: for bytes from a file that is a corrupt file
/// too, and it is reported as one.
fn decode_record<B: Backend, R: burn::record::Record<B>>(
    what: &str,
    bytes: &[u8],
    device: &B::Device,
) -> Result<R, RlError> {
    use burn::record::BurnRecord;
    type Item<B, R> = BurnRecord<<R as burn::record::Record<B>>::Item<FullPrecisionSettings>, B>;
    fn with_limit<const LIMIT: usize, T: serde::de::DeserializeOwned>(
        bytes: &[u8],
    ) -> Result<T, bincode::error::DecodeError> {
        let config = bincode::config::standard().with_limit::<LIMIT>();
        bincode::serde::decode_from_slice(bytes, config).map(|(v, _)| v)
    }
    let corrupt = |why: String| RlError::Checkpoint(format!("{what}: {why}"));
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        let record: Item<B, R> = match bytes.len() {
            n if n <= 1 << 20 => with_limit::<{ 32 << 20 }, _>(bytes),
            n if n <= 16 << 20 => with_limit::<{ 512 << 20 }, _>(bytes),
            _ => with_limit::<{ usize::MAX }, _>(bytes),
        }
        .map_err(|e| corrupt(format!("the bytes are truncated or corrupt ({e})")))?;
        Ok(R::from_item(record.item, device))
    }))
    .unwrap_or_else(|_| {
        Err(corrupt(
            "the bytes are corrupt (burn could not load them)".into(),
        ))
    })
}

/// The shapes of a module's float parameters, in visiting order.
fn param_shapes<B: Backend, M: Module<B>>(m: &M) -> Vec<Vec<usize>> {
    struct Shapes(Vec<Vec<usize>>);
    impl<B: Backend> burn::module::ModuleVisitor<B> for Shapes {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<B, D>>) {
            self.0.push(param.val().dims().to_vec());
        }
    }
    let mut v = Shapes(Vec::new());
    m.visit(&mut v);
    v.0
}

/// Loads parameters written by [`module_bytes`] into a module of the same structure; bytes
/// that do not decode, or whose parameters have other shapes than `m`'s, are an error.
pub fn load_module<B: Backend, M: Module<B>>(
    m: M,
    bytes: &[u8],
    device: &B::Device,
) -> Result<M, RlError> {
    let expected = param_shapes(&m);
    let record: M::Record = decode_record("loading a network", bytes, device)?;
    // burn asserts that a record has as many layers as the module (a panic otherwise).
    let fit = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| m.load_record(record)));
    let Ok(loaded) = fit else {
        return Err(RlError::Checkpoint(
            "loading a network: it has another structure than this network".into(),
        ));
    };
    let found = param_shapes(&loaded);
    if found != expected {
        return Err(RlError::Checkpoint(format!(
            "loading a network: its parameters have shapes {found:?}, this network's are \
             {expected:?}"
        )));
    }
    Ok(loaded)
}

/// Any burn record (an optimiser state) as bytes.
pub fn record_bytes<B: Backend, R: burn::record::Record<B>>(r: R) -> Result<Vec<u8>, RlError> {
    BinBytesRecorder::<FullPrecisionSettings>::default()
        .record(r, ())
        .map_err(|e| RlError::Checkpoint(format!("recording optimiser state: {e}")))
}

/// The inverse of [`record_bytes`] (bytes that do not decode are an error).
pub fn load_record<B: Backend, R: burn::record::Record<B>>(
    bytes: &[u8],
    device: &B::Device,
) -> Result<R, RlError> {
    decode_record("loading optimiser state", bytes, device)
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
