//! PEARL's task posterior (Rakelly et al., 2019): every context transition gives a diagonal
//! Gaussian factor over the latent task variable z; the posterior of a task is the
//! normalised product of its factors, which does not depend on their order. The KL penalty
//! keeps it near the prior N(0, I); z is drawn with the reparameterisation trick, so the
//! encoder learns from the losses of whatever is conditioned on z.

use crate::rl::nets::softplus;
use burn::tensor::backend::Backend;
use burn::tensor::Tensor;

/// Smallest variance of a factor: softplus outputs are clamped to it (as in PEARL), so a
/// factor's precision stays finite.
pub const MIN_VARIANCE: f64 = 1e-7;

/// One diagonal Gaussian per task: means and variances `[T, z]`.
#[derive(Clone, Debug)]
pub struct Gaussian<B: Backend> {
    /// Means `[T, z]`.
    pub mean: Tensor<B, 2>,
    /// Variances `[T, z]`.
    pub var: Tensor<B, 2>,
}

impl<B: Backend> Gaussian<B> {
    /// The posterior from the encoder's output for each context transition, `[T, N, 2 z]`
    /// (the factor's mean, then its variance before softplus).
    pub fn from_factors(out: Tensor<B, 3>, z_dim: usize) -> Self {
        let mean = out.clone().narrow(2, 0, z_dim);
        let var = softplus(out.narrow(2, z_dim, z_dim)).clamp_min(MIN_VARIANCE);
        Self::product(mean, var)
    }

    /// The normalised product of the factors N(mean_n, var_n) `[T, N, z]` of each task:
    /// its precision is the sum of the factors' precisions, its mean their
    /// precision-weighted mean.
    pub fn product(mean: Tensor<B, 3>, var: Tensor<B, 3>) -> Self {
        let precision = var.recip();
        let var_post = precision.clone().sum_dim(1).recip();
        let mean_post = (mean * precision).sum_dim(1) * var_post.clone();
        Self {
            mean: mean_post.squeeze_dim(1),
            var: var_post.squeeze_dim(1),
        }
    }

    /// KL(this || N(0, I)) of each task, `[T]`: 0.5 sum_j (var_j + mean_j^2 - 1 - ln var_j).
    pub fn kl_to_standard_normal(&self) -> Tensor<B, 1> {
        (self.var.clone() + self.mean.clone().square() - self.var.clone().log())
            .sub_scalar(1.0)
            .sum_dim(1)
            .mul_scalar(0.5)
            .squeeze_dim(1)
    }

    /// A reparameterised sample mean + sqrt(var) eps, from standard normal noise `[T, z]`.
    pub fn sample(&self, eps: Tensor<B, 2>) -> Tensor<B, 2> {
        self.mean.clone() + self.var.clone().sqrt() * eps
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;
    use macaw_core::Cpu;

    fn t3(v: &[f64], shape: [usize; 3]) -> Tensor<Cpu, 3> {
        let v: Vec<f32> = v.iter().map(|&x| x as f32).collect();
        Tensor::from_data(TensorData::new(v, shape), &Default::default())
    }

    fn host<const D: usize>(t: Tensor<Cpu, D>) -> Vec<f64> {
        t.into_data()
            .to_vec::<f32>()
            .unwrap()
            .into_iter()
            .map(f64::from)
            .collect()
    }

    fn close(a: &[f64], b: &[f64], tol: f64, what: &str) {
        assert_eq!(a.len(), b.len(), "{what}: lengths");
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert!(
                (x - y).abs() <= tol * (1.0 + y.abs()),
                "{what}[{i}]: {x} vs {y}"
            );
        }
    }

    // Two tasks, three factors, z of size 2.
    const MEAN: [f64; 12] = [
        0.5, -1.0, 1.5, 0.2, -0.3, 0.0, // task 0: factors (0.5, -1), (1.5, 0.2), (-0.3, 0)
        2.0, 1.0, -2.0, 0.5, 0.1, 0.1, // task 1
    ];
    const VAR: [f64; 12] = [
        1.0, 0.5, 0.25, 2.0, 4.0, 1.0, //
        0.1, 1.0, 0.2, 3.0, 1.5, 0.7,
    ];

    #[test]
    fn product_is_the_closed_form() {
        let post = Gaussian::product(t3(&MEAN, [2, 3, 2]), t3(&VAR, [2, 3, 2]));
        let (mut mean, mut var) = (vec![], vec![]);
        for t in 0..2 {
            for j in 0..2 {
                let f = |n: usize| (MEAN[t * 6 + n * 2 + j], VAR[t * 6 + n * 2 + j]);
                let precision: f64 = (0..3).map(|n| 1.0 / f(n).1).sum();
                let weighted: f64 = (0..3).map(|n| f(n).0 / f(n).1).sum();
                var.push(1.0 / precision);
                mean.push(weighted / precision);
            }
        }
        close(&host(post.mean), &mean, 1e-6, "mean");
        close(&host(post.var), &var, 1e-6, "var");
    }

    #[test]
    fn product_ignores_the_order_of_the_context() {
        let a = Gaussian::product(t3(&MEAN, [2, 3, 2]), t3(&VAR, [2, 3, 2]));
        // Factors of each task in the order 2, 0, 1.
        let permute = |v: &[f64]| -> Vec<f64> {
            (0..2)
                .flat_map(|t| {
                    [2, 0, 1]
                        .into_iter()
                        .flat_map(move |n| [t * 6 + n * 2, t * 6 + n * 2 + 1])
                })
                .map(|i| v[i])
                .collect()
        };
        let b = Gaussian::product(
            t3(&permute(&MEAN), [2, 3, 2]),
            t3(&permute(&VAR), [2, 3, 2]),
        );
        close(&host(a.mean), &host(b.mean), 1e-6, "mean");
        close(&host(a.var), &host(b.var), 1e-6, "var");
    }

    #[test]
    fn one_factor_is_its_own_posterior() {
        // Encoder output: means, then raw variances through softplus (clamped at MIN_VARIANCE).
        let out = t3(&[0.3, -0.7, 0.0, -40.0], [1, 1, 4]);
        let post = Gaussian::from_factors(out, 2);
        close(&host(post.mean), &[0.3, -0.7], 1e-6, "mean");
        let softplus0 = 2f64.ln();
        close(&host(post.var), &[softplus0, MIN_VARIANCE], 1e-5, "var");
        // Far beyond where e^x overflows f32 (x = 88), the variance is x itself, not infinity.
        let wide = Gaussian::from_factors(t3(&[0.0, 200.0], [1, 1, 2]), 1);
        close(&host(wide.var), &[200.0], 1e-6, "var of a wide factor");
        close(&host(wide.mean), &[0.0], 1e-6, "mean of a wide factor");
    }

    #[test]
    fn kl_is_the_closed_form() {
        let post = Gaussian::product(t3(&MEAN, [2, 3, 2]), t3(&VAR, [2, 3, 2]));
        let (m, v) = (host(post.mean.clone()), host(post.var.clone()));
        let want: Vec<f64> = (0..2)
            .map(|t| {
                (0..2)
                    .map(|j| {
                        let (m, v) = (m[t * 2 + j], v[t * 2 + j]);
                        0.5 * (v + m * m - 1.0 - v.ln())
                    })
                    .sum()
            })
            .collect();
        close(&host(post.kl_to_standard_normal()), &want, 1e-5, "kl");
        // The prior itself has no divergence.
        let prior = Gaussian::<Cpu> {
            mean: Tensor::zeros([1, 5], &Default::default()),
            var: Tensor::ones([1, 5], &Default::default()),
        };
        close(
            &host(prior.kl_to_standard_normal()),
            &[0.0],
            1e-7,
            "kl of the prior",
        );
    }

    #[test]
    fn sample_is_mean_plus_scaled_noise() {
        let post = Gaussian::<Cpu> {
            mean: Tensor::from_data(
                TensorData::new(vec![1.0f32, -2.0], [1, 2]),
                &Default::default(),
            ),
            var: Tensor::from_data(
                TensorData::new(vec![4.0f32, 0.25], [1, 2]),
                &Default::default(),
            ),
        };
        let eps = Tensor::from_data(
            TensorData::new(vec![0.5f32, -2.0], [1, 2]),
            &Default::default(),
        );
        close(&host(post.sample(eps)), &[2.0, -3.0], 1e-6, "sample");
    }
}
