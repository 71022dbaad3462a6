//! Adam with one learning rate per tensor (MACAW uses three groups), PyTorch's formula and
//! defaults. burn's optimisers work on `Module`s with one learning rate per call; ours is a
//! flat parameter list, and the update is one fused pass over host memory per tensor (the
//! step is memory-bound: read p, g, m, v once, write p, m, v once; a W^wt gradient given as
//! factors is formed row block by row block instead of read), shared by the cores on native
//! targets. A step can also return `W z` of a W^wt and its layer's z after the update,
//! computed block by block while each block of W^wt is in the cache (the next meta-step then
//! needs no pass over W^wt for it).

use crate::config::AdamConfig;
use crate::host::kernels::{fresh_vec, Out};
use crate::host::tape::Factors;
use crate::host::TensorGrad;
use std::mem::MaybeUninit;

/// Adam's moments and step count, in host memory.
#[derive(Clone, Debug, PartialEq)]
pub struct Adam {
    /// Learning rate of each tensor.
    pub lrs: Vec<f64>,
    /// Constants.
    pub config: AdamConfig,
    /// Steps taken.
    pub step: u64,
    /// First moments, one vector per tensor.
    pub m: Vec<Vec<f32>>,
    /// Second moments, one vector per tensor.
    pub v: Vec<Vec<f32>>,
}

/// Runs `f` on matching chunks of the slices, halving them while they are large so that
/// both cores share the work ([`crate::host::parallel`]; elementwise, so the result does not
/// depend on where a chunk ran).
fn for_chunks(
    p: &mut [f32],
    g: &[f32],
    m: &mut [f32],
    v: &mut [f32],
    f: &(impl Fn(&mut [f32], &[f32], &mut [f32], &mut [f32]) + Sync),
) {
    if p.len() >= 1 << 16 {
        let mid = p.len() / 2 / 16 * 16;
        let (p0, p1) = p.split_at_mut(mid);
        let (g0, g1) = g.split_at(mid);
        let (m0, m1) = m.split_at_mut(mid);
        let (v0, v1) = v.split_at_mut(mid);
        crate::host::parallel::join(
            || for_chunks(p0, g0, m0, v0, f),
            || for_chunks(p1, g1, m1, v1, f),
        );
        return;
    }
    f(p, g, m, v)
}

impl Adam {
    /// Zero moments for tensors of these sizes.
    pub fn new(sizes: &[usize], lrs: Vec<f64>, config: AdamConfig) -> Self {
        let zeros: Vec<Vec<f32>> = sizes.iter().map(|&n| vec![0.0; n]).collect();
        Self {
            lrs,
            config,
            step: 0,
            m: zeros.clone(),
            v: zeros,
        }
    }

    /// One update of `params` in place with `grads` (same sizes).
    pub fn update(&mut self, params: &mut [Vec<f32>], grads: &[Vec<f32>]) {
        crate::host::parallel::on_pool(|| {
            self.update_here(params, &[], |i| Grad::Values(&grads[i]))
        });
    }

    /// One update with gradients as values or, for the W^wt, as factors whose rows are formed
    /// block by block as the pass goes (the same values as written out, so the same update as
    /// [`Adam::update`] with the written-out gradients), also returning `W_i z_j` (`[P]`) after the update for each pair
    /// `(i, j)` of `products` where tensor `i` (`[P, c]`) has factored gradients and `j`
    /// (`[c]`) dense ones; `None` for the other pairs, and where the blocks' products could
    /// differ from one product of the whole (the AVX2 kernels of [`crate::host::skinny`] give
    /// every row the same value either way). `j` is updated before `i`.
    pub(crate) fn update_with_products(
        &mut self,
        params: &mut [Vec<f32>],
        grads: &[TensorGrad<f32>],
        products: &[(usize, usize)],
    ) -> Vec<Option<Vec<f32>>> {
        let blockwise = crate::host::skinny::rows_are_exact_blockwise();
        let fused: Vec<Option<usize>> = (0..params.len())
            .map(|i| {
                let &(_, j) = products.iter().find(|&&(w, _)| w == i)?;
                let ok = blockwise
                    && matches!(grads[i], TensorGrad::Factored(_))
                    && matches!(grads[j], TensorGrad::Dense(_));
                ok.then_some(j)
            })
            .collect();
        let mut out = crate::host::parallel::on_pool(|| {
            self.update_here(params, &fused, |i| match &grads[i] {
                TensorGrad::Dense(v) => Grad::Values(v),
                TensorGrad::Factored(f) => Grad::Factors(f),
            })
        });
        products.iter().map(|&(i, _)| out[i].take()).collect()
    }

    /// One update; returns, for each tensor `i` with `fused[i] = Some(j)`, `W_i z_j` after
    /// it (tensors without one are updated first, so z_j is new).
    fn update_here<'g>(
        &mut self,
        params: &mut [Vec<f32>],
        fused: &[Option<usize>],
        grad: impl Fn(usize) -> Grad<'g>,
    ) -> Vec<Option<Vec<f32>>> {
        self.step += 1;
        let (b1, b2, eps) = (
            self.config.beta1 as f32,
            self.config.beta2 as f32,
            self.config.eps as f32,
        );
        let bias1 = 1.0 - self.config.beta1.powi(self.step as i32);
        let bias2_sqrt = ((1.0 - self.config.beta2.powi(self.step as i32)).sqrt()) as f32;
        let mut products: Vec<Option<Vec<f32>>> = vec![None; params.len()];
        let partner = |i: usize| fused.get(i).copied().flatten();
        let (later, first): (Vec<usize>, Vec<usize>) =
            (0..params.len()).partition(|&i| partner(i).is_some());
        for i in first.into_iter().chain(later) {
            let lr = self.lrs[i];
            // A frozen tensor (lr 0) keeps its values: p - 0 * finite = p. No branch in the
            // loop, so it vectorises.
            let step = (lr / bias1) as f32;
            let adam = |p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]| {
                for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
                    *m = b1 * *m + (1.0 - b1) * g;
                    *v = b2 * *v + (1.0 - b2) * g * g;
                    *p -= step * *m / (v.sqrt() / bias2_sqrt + eps);
                }
            };
            let (m, v) = (&mut self.m[i], &mut self.v[i]);
            match (grad(i), partner(i)) {
                (Grad::Values(g), _) => for_chunks(&mut params[i], g, m, v, &adam),
                (Grad::Factors(f), None) => for_rows(&mut params[i], f, m, v, 0, None, &adam),
                (Grad::Factors(f), Some(j)) => {
                    let z = std::mem::take(&mut params[j]);
                    let wz = fresh_vec(params[i].len() / f.c, |o| {
                        let Out::Fresh(o) = o else {
                            unreachable!("fresh storage")
                        };
                        for_rows(&mut params[i], f, m, v, 0, Some((o, &z)), &adam);
                    });
                    params[j] = z;
                    products[i] = Some(wz);
                }
            }
        }
        products
    }
}

/// A gradient as [`Adam::update_here`] reads it.
enum Grad<'g> {
    Values(&'g [f32]),
    Factors(&'g Factors<f32>),
}

/// Runs `f` on blocks of rows of a tensor whose gradient is given as factors (its rows from
/// `row0` on), forming each block's gradient rows in a small buffer first; halves the rows
/// while they are many, as [`for_chunks`] does. With `times = (out, z)`, each block's rows of
/// `p z` (after `f`) go into `out` (one value per row).
#[allow(clippy::type_complexity)]
fn for_rows(
    p: &mut [f32],
    grad: &Factors<f32>,
    m: &mut [f32],
    v: &mut [f32],
    row0: usize,
    times: Option<(&mut [MaybeUninit<f32>], &[f32])>,
    f: &(impl Fn(&mut [f32], &[f32], &mut [f32], &mut [f32]) + Sync),
) {
    let c = grad.c;
    let rows = p.len() / c;
    if p.len() >= 1 << 16 {
        let mid = rows / 2;
        let (p0, p1) = p.split_at_mut(mid * c);
        let (m0, m1) = m.split_at_mut(mid * c);
        let (v0, v1) = v.split_at_mut(mid * c);
        let (t0, t1) = match times {
            Some((out, z)) => {
                let (o0, o1) = out.split_at_mut(mid);
                (Some((o0, z)), Some((o1, z)))
            }
            None => (None, None),
        };
        crate::host::parallel::join(
            || for_rows(p0, grad, m0, v0, row0, t0, f),
            || for_rows(p1, grad, m1, v1, row0 + mid, t1, f),
        );
        return;
    }
    let mut times = times;
    const BLOCK: usize = 64;
    let mut q = 0;
    while q < rows {
        let n = (rows - q).min(BLOCK);
        let g = fresh_vec(n * c, |o| grad.rows_into(o, (row0 + q, row0 + q + n)));
        let range = q * c..(q + n) * c;
        f(
            &mut p[range.clone()],
            &g,
            &mut m[range.clone()],
            &mut v[range.clone()],
        );
        if let Some((out, z)) = times.as_mut() {
            let dst = Out::Fresh(&mut out[q..q + n]);
            crate::host::skinny::rows_times_wt(dst, z, &p[range], 1, n, c);
        }
        q += n;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn wave(n: usize, s: f32) -> Vec<f32> {
        (0..n).map(|i| (i as f32 * s).sin()).collect()
    }

    /// A gradient `[p, c]` as the factors of k rank-one contributions.
    fn factors(k: usize, p: usize, c: usize) -> Factors<f32> {
        Factors {
            lhs: wave(k * p, 0.37),
            rhs: wave(k * c, 0.11),
            k,
            p,
            c,
        }
    }

    /// Adam with a W^wt gradient given as factors takes the same step as with the gradient
    /// written out (large enough to be halved over the cores and to span several blocks).
    #[test]
    fn factored_gradients_give_the_same_update() {
        let (p, c) = (1500, 45);
        let factors = factors(7, p, c);
        let small = wave(30, 0.5);
        let params = vec![wave(p * c, 0.01), wave(30, 0.2)];
        let config = AdamConfig::default();
        let mut dense = Adam::new(&[p * c, 30], vec![1e-3, 1e-2], config);
        let mut factored = dense.clone();
        let (mut a, mut b) = (params.clone(), params);
        for _ in 0..2 {
            dense.update(&mut a, &[factors.dense(), small.clone()]);
            let grads = [
                TensorGrad::Factored(factors.clone()),
                TensorGrad::Dense(small.clone()),
            ];
            factored.update_with_products(&mut b, &grads, &[]);
        }
        assert_eq!(a, b);
        assert_eq!(dense, factored);
        assert_ne!(a[0], wave(p * c, 0.01), "the step moved the parameters");
    }

    /// The products returned with an update are W z of the updated tensors, as one product
    /// of the whole W^wt computes them; the update itself is the same as without them.
    #[test]
    fn products_after_an_update_equal_the_product_of_the_new_values() {
        let (p, c) = (2100, 100);
        let params = vec![wave(c, 0.3), wave(p * c, 0.01)];
        let grads = [
            TensorGrad::Dense(wave(c, 0.7)),
            TensorGrad::Factored(factors(5, p, c)),
        ];
        let mut plain = Adam::new(&[c, p * c], vec![1e-2, 1e-3], AdamConfig::default());
        let mut fused = plain.clone();
        let (mut a, mut b) = (params.clone(), params);
        plain.update_with_products(&mut a, &grads, &[]);
        let products = fused.update_with_products(&mut b, &grads, &[(1, 0), (0, 1)]);
        assert_eq!((&a, &plain), (&b, &fused), "the same update");
        assert!(products[1].is_none(), "tensor 0 has no factored gradient");
        let mut whole = vec![0.0f32; p];
        crate::host::skinny::rows_times_wt(Out::Add(&mut whole), &b[0], &b[1], 1, p, c);
        if crate::host::skinny::rows_are_exact_blockwise() {
            assert_eq!(products[0].as_deref(), Some(whole.as_slice()));
        } else {
            assert!(products[0].is_none());
        }
    }
}
