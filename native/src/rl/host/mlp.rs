//! A ReLU MLP in host memory with its hand-written backward pass: the collectors' actor and
//! critics. Layer `l` is `theta_l = [W (d_in x d_out, row-major) ; b]`, the layout of burn's
//! `Linear` in [`crate::rl::nets::Mlp`], so both engines start from the same draws.

use macaw_core::host::kernels::{affine, fresh_vec, param_grad, times_wt, wide, Real};
use rand::Rng;

/// `widths[0] -> ... -> widths[last]`, ReLU between layers, none on the output.
#[derive(Clone, Debug, PartialEq)]
pub struct HostMlp<R> {
    /// Layer widths, input first.
    pub widths: Vec<usize>,
    /// One `[W ; b]` per layer.
    pub thetas: Vec<Vec<R>>,
}

/// What the backward pass needs from a forward pass over `rows` rows: the input (borrowed)
/// and every layer's output (after ReLU for the hidden layers, raw for the last).
pub struct Tape<'x, R> {
    /// Rows of the batch.
    pub rows: usize,
    /// `[rows, widths[0]]`.
    pub input: &'x [R],
    /// `[hidden..., output]`, each `[rows, width]`.
    pub acts: Vec<Vec<R>>,
}

impl<R> Tape<'_, R> {
    /// The network's output `[rows, widths[last]]`.
    pub fn output(&self) -> &[R] {
        self.acts.last().expect("a network has a layer")
    }

    /// The input of layer `l`.
    fn layer_input(&self, l: usize) -> &[R] {
        if l == 0 {
            self.input
        } else {
            &self.acts[l - 1]
        }
    }
}

impl HostMlp<f32> {
    /// PyTorch's `nn.Linear` initialisation, weights then bias of each layer drawn from
    /// U(-1/sqrt(fan_in), 1/sqrt(fan_in)) in the order [`crate::rl::nets::Mlp::new`] draws
    /// them.
    pub fn new(widths: &[usize], rng: &mut impl Rng) -> Self {
        let thetas = widths
            .windows(2)
            .map(|w| {
                let bound = 1.0 / (w[0] as f32).sqrt();
                (0..(w[0] + 1) * w[1])
                    .map(|_| rng.random_range(-bound..bound))
                    .collect()
            })
            .collect();
        Self {
            widths: widths.to_vec(),
            thetas,
        }
    }
}

impl<R: Real> HostMlp<R> {
    /// The same network in another precision (for the f64 gradient checks).
    pub fn cast<S: Real>(&self) -> HostMlp<S> {
        HostMlp {
            widths: self.widths.clone(),
            thetas: self
                .thetas
                .iter()
                .map(|t| t.iter().map(|&v| S::from_f64(v.to_f64())).collect())
                .collect(),
        }
    }

    /// Parameters per layer.
    pub fn sizes(&self) -> Vec<usize> {
        self.thetas.iter().map(Vec::len).collect()
    }

    /// Forward pass over `rows` rows of `x` (`[rows, widths[0]]`), keeping what the backward
    /// pass needs.
    pub fn forward<'x>(&self, x: &'x [R], rows: usize) -> Tape<'x, R> {
        debug_assert_eq!(x.len(), rows * self.widths[0]);
        let last = self.thetas.len() - 1;
        let mut acts: Vec<Vec<R>> = Vec::with_capacity(self.thetas.len());
        for (l, theta) in self.thetas.iter().enumerate() {
            let (d_in, d_out) = (self.widths[l], self.widths[l + 1]);
            let h = acts.last().map_or(x, Vec::as_slice);
            let mut y = fresh_vec(rows * d_out, |o| affine(o, h, theta, rows, d_in, d_out));
            if l < last {
                relu(&mut y);
            }
            acts.push(y);
        }
        Tape {
            rows,
            input: x,
            acts,
        }
    }

    /// The output alone.
    pub fn apply(&self, x: &[R], rows: usize) -> Vec<R> {
        self.forward(x, rows).acts.pop().expect("output")
    }

    /// Backward pass from `d_out` (the loss's gradient with respect to the output, `[rows,
    /// widths[last]]`): the gradient of every `theta_l` when `params` is set (else empty
    /// vectors), and the gradient with respect to the input when `input` is set.
    pub fn backward(
        &self,
        tape: &Tape<R>,
        d_out: Vec<R>,
        params: bool,
        input: bool,
    ) -> (Vec<Vec<R>>, Option<Vec<R>>) {
        let rows = tape.rows;
        let mut grads = vec![Vec::new(); self.thetas.len()];
        let mut dp = d_out;
        for l in (0..self.thetas.len()).rev() {
            let (d_in, d_out) = (self.widths[l], self.widths[l + 1]);
            let h = tape.layer_input(l);
            if params {
                grads[l] = fresh_vec((d_in + 1) * d_out, |o| {
                    param_grad(o, h, &dp, rows, d_in, d_out)
                });
            }
            if l == 0 && !input {
                break;
            }
            let w = &self.thetas[l][..d_in * d_out];
            let mut dh = fresh_vec(rows * d_in, |o| times_wt(o, &dp, w, rows, d_in, d_out));
            if l == 0 {
                return (grads, Some(dh));
            }
            relu_backward(&mut dh, h);
            dp = dh;
        }
        (grads, None)
    }

    /// `self <- (1 - tau) self + tau source`, elementwise (as burn computes it in
    /// [`crate::rl::nets::Mlp::polyak`]: both factors rounded to `R` first).
    pub fn polyak(&mut self, source: &HostMlp<R>, tau: f64) {
        let (keep, take) = (R::from_f64(1.0 - tau), R::from_f64(tau));
        for (t, s) in self.thetas.iter_mut().zip(&source.thetas) {
            t.iter_mut()
                .zip(s)
                .for_each(|(t, &s)| *t = *t * keep + s * take);
        }
    }
}

/// ReLU in place, as burn's (`x <= 0` becomes 0, NaN stays), written as a select so that it
/// compiles to vector blends instead of a branch per value (random signs mispredict).
fn relu<R: Real>(y: &mut [R]) {
    wide(
        #[inline(always)]
        || {
            for v in y.iter_mut() {
                let x = *v;
                *v = if x <= R::zero() { R::zero() } else { x };
            }
        },
    );
}

/// The gradient through ReLU: it passes where the layer's output `h` is positive.
fn relu_backward<R: Real>(d: &mut [R], h: &[R]) {
    wide(
        #[inline(always)]
        || {
            for (d, &a) in d.iter_mut().zip(h) {
                let g = *d;
                *d = if a > R::zero() { g } else { R::zero() };
            }
        },
    );
}

/// `a += b`, elementwise, for gradients computed in parts.
pub fn add_into<R: Real>(a: &mut [Vec<R>], b: &[Vec<R>]) {
    for (a, b) in a.iter_mut().zip(b) {
        a.iter_mut().zip(b).for_each(|(a, &b)| *a += b);
    }
}

/// `[a | b]` row by row, for `a [rows, ca]` and `b [rows, cb]`.
pub fn concat_cols<R: Copy>(a: &[R], ca: usize, b: &[R], cb: usize, rows: usize) -> Vec<R> {
    let mut out = Vec::with_capacity(rows * (ca + cb));
    for i in 0..rows {
        out.extend_from_slice(&a[i * ca..(i + 1) * ca]);
        out.extend_from_slice(&b[i * cb..(i + 1) * cb]);
    }
    out
}

/// Columns `from..from + n` of a row-major `[rows, cols]` matrix.
pub fn cols_of<R: Copy>(x: &[R], cols: usize, from: usize, n: usize) -> Vec<R> {
    x.chunks_exact(cols)
        .flat_map(|r| r[from..from + n].iter().copied())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// The backward pass against central differences in f64, parameters and input, for
    /// L = sum(out * c).
    #[test]
    fn backward_is_the_derivative() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let net = HostMlp::new(&[4, 7, 5, 2], &mut rng).cast::<f64>();
        let rows = 3;
        let x: Vec<f64> = (0..rows * 4).map(|i| (i as f64 * 0.7).sin()).collect();
        let c: Vec<f64> = (0..rows * 2).map(|i| (i as f64 * 1.3).cos()).collect();
        let loss = |n: &HostMlp<f64>, x: &[f64]| -> f64 {
            n.apply(x, rows).iter().zip(&c).map(|(o, c)| o * c).sum()
        };
        let tape = net.forward(&x, rows);
        let (grads, dx) = net.backward(&tape, c.clone(), true, true);
        let h = 1e-6;
        for (l, g) in grads.iter().enumerate() {
            for (i, &gi) in g.iter().enumerate() {
                let (mut up, mut down) = (net.clone(), net.clone());
                up.thetas[l][i] += h;
                down.thetas[l][i] -= h;
                let fd = (loss(&up, &x) - loss(&down, &x)) / (2.0 * h);
                assert!((fd - gi).abs() < 1e-7, "layer {l} entry {i}: {gi} vs {fd}");
            }
        }
        for (i, &gi) in dx.expect("input gradient").iter().enumerate() {
            let (mut up, mut down) = (x.clone(), x.clone());
            up[i] += h;
            down[i] -= h;
            let fd = (loss(&net, &up) - loss(&net, &down)) / (2.0 * h);
            assert!((fd - gi).abs() < 1e-7, "input {i}: {gi} vs {fd}");
        }
        let (only_params, none) = net.backward(&tape, c, true, false);
        assert_eq!(only_params, grads);
        assert!(none.is_none());
    }

    #[test]
    fn polyak_mixes_towards_the_source() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut t = HostMlp::new(&[2, 3, 1], &mut rng);
        let s = HostMlp::new(&[2, 3, 1], &mut rng);
        let before = t.clone();
        t.polyak(&s, 0.25);
        for l in 0..2 {
            for i in 0..t.thetas[l].len() {
                let want = before.thetas[l][i] * 0.75 + s.thetas[l][i] * 0.25;
                assert_eq!(t.thetas[l][i], want);
            }
        }
    }
}
