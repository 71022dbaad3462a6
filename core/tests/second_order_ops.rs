//! Second derivatives of every op family the losses use, through burn's nested autodiff
//! (`Autodiff<Autodiff<Flex>>`), against f64 finite differences of the first derivative.
//! (The meta-step itself differentiates written-out gradients with first-order autodiff; this
//! checks the backend for any code that nests autodiff, such as a straightforward reference.)

mod common;

use burn::backend::Autodiff;
use burn::tensor::activation::{relu, softplus};
use burn::tensor::backend::Backend;
use burn::tensor::{Tensor, TensorData};
use macaw_core::Cpu;
use rand::{Rng, SeedableRng};

type I = Autodiff<Cpu>;
type O = Autodiff<I>;

const OPS: [&str; 12] = [
    "matmul",
    "relu",
    "tanh",
    "exp",
    "log",
    "reshape",
    "slice+cat",
    "mean",
    "softplus",
    "clamp",
    "mask_fill",
    "swap_dims",
];

/// A scalar-valued function of x `[3, 4]` built around one op family.
fn f<B: Backend>(op: usize, x: Tensor<B, 2>, m: Tensor<B, 2>) -> Tensor<B, 1> {
    let y = match OPS[op] {
        "matmul" => x.clone().matmul(m).powi_scalar(2),
        "relu" => relu(x.clone()) * x.clone() * x,
        "tanh" => x.tanh(),
        "exp" => x.exp(),
        "log" => (x.powi_scalar(2).add_scalar(0.5)).log(),
        "reshape" => x.clone().reshape([4, 3]).powi_scalar(3).reshape([3, 4]) * m.narrow(0, 0, 3),
        "slice+cat" => Tensor::cat(
            vec![
                x.clone().narrow(1, 1, 3).powi_scalar(3),
                x.narrow(1, 0, 1).exp(),
            ],
            1,
        ),
        "mean" => x.clone().mean_dim(1).powi_scalar(2) * x.sum_dim(0).sum_dim(1),
        "softplus" => softplus(x, 1.0),
        "clamp" => x.clone().clamp_max(0.3).powi_scalar(2) * x,
        "mask_fill" => x
            .clone()
            .powi_scalar(3)
            .mask_fill(x.lower_equal_elem(0.0), 0.0),
        "swap_dims" => {
            x.clone()
                .swap_dims(0, 1)
                .matmul(x.clone())
                .powi_scalar(2)
                .sum_dim(1)
                .reshape([1, 4])
                * x.narrow(0, 0, 1)
        }
        _ => unreachable!(),
    };
    y.sum()
}

fn t2<B: Backend>(v: &[f32], shape: [usize; 2]) -> Tensor<B, 2> {
    Tensor::from_data(TensorData::new(v.to_vec(), shape), &Default::default())
}

fn host<B: Backend>(t: Tensor<B, 2>) -> Vec<f64> {
    t.into_data().iter::<f64>().collect()
}

/// First derivative with plain first-order autodiff.
fn grad_at(op: usize, x: &[f32], m: &[f32], shift: &[f64], h: f64) -> Vec<f64> {
    let xs: Vec<f64> = x
        .iter()
        .zip(shift)
        .map(|(a, s)| *a as f64 + h * s)
        .collect();
    let xt =
        Tensor::<I, 2>::from_data(TensorData::new(xs, [3, 4]), &Default::default()).require_grad();
    let g = f(op, xt.clone(), t2::<I>(m, [4, 4])).backward();
    host(xt.grad(&g).unwrap())
}

#[test]
fn nested_autodiff_second_derivatives_match_finite_differences() {
    common::use_f64();
    let mut rng = rand::rngs::StdRng::seed_from_u64(4);
    // Keep entries away from the kinks of relu, clamp and mask_fill.
    let x: Vec<f32> = (0..12)
        .map(|_| {
            let v: f32 = rng.random_range(0.1..1.0);
            if rng.random::<bool>() {
                v
            } else {
                -v
            }
        })
        .collect();
    let m: Vec<f32> = (0..16).map(|_| rng.random_range(-1.0..1.0)).collect();
    let s: Vec<f32> = (0..12).map(|_| rng.random_range(-1.0..1.0)).collect();
    for (op, name) in OPS.iter().enumerate() {
        let x_inner = t2::<I>(&x, [3, 4]).require_grad();
        let x_outer = Tensor::<O, 2>::from_inner(x_inner.clone()).require_grad();
        let inner_loss = f(op, x_outer.clone(), t2::<O>(&m, [4, 4]));
        let g = x_outer.grad(&inner_loss.backward()).unwrap();
        let outer_loss = (g * t2::<I>(&s, [3, 4])).sum();
        let hvp = host(
            x_inner
                .grad(&outer_loss.backward())
                .expect("second derivative exists"),
        );
        let sd: Vec<f64> = s.iter().map(|v| *v as f64).collect();
        let h = 1e-6;
        let (gp, gm) = (grad_at(op, &x, &m, &sd, h), grad_at(op, &x, &m, &sd, -h));
        for i in 0..12 {
            let fd = (gp[i] - gm[i]) / (2.0 * h);
            assert!(
                (hvp[i] - fd).abs() < 1e-6 * fd.abs().max(1.0),
                "{}: entry {i}: {} vs {fd}",
                name,
                hvp[i]
            );
        }
    }
}
