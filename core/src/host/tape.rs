//! A small reverse-mode tape over rank-3 host arrays `[t, r, c]` (row-major), with just the
//! operations the MACAW objective needs. Every operation records its inputs; a node whose
//! inputs carry no gradient is a constant and records nothing to differentiate, so the same
//! code computes adaptation (all constants), first-order and second-order meta-gradients.
//!
//! The leading dimension `t` is the task: `1` broadcasts over tasks. Matrix products go to the
//! `gemm` crate with explicit strides, so transposes are never materialised.

use std::borrow::Cow;

use super::kernels::{self, Out, Real};
use super::skinny;

/// A node of a [`Tape`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Var(pub(crate) usize);

/// A rank-3 array, owned or borrowed.
#[derive(Clone, Debug)]
pub(crate) struct Arr<'a, R: Real> {
    /// `[t, r, c]`.
    pub shape: [usize; 3],
    /// Row-major values.
    pub data: Cow<'a, [R]>,
}

impl<'a, R: Real> Arr<'a, R> {
    /// An owned array.
    pub fn owned(shape: [usize; 3], data: Vec<R>) -> Self {
        debug_assert_eq!(shape.iter().product::<usize>(), data.len());
        Self {
            shape,
            data: Cow::Owned(data),
        }
    }

    /// A borrowed array.
    pub fn borrowed(shape: [usize; 3], data: &'a [R]) -> Self {
        assert_eq!(shape.iter().product::<usize>(), data.len(), "array size");
        Self {
            shape,
            data: Cow::Borrowed(data),
        }
    }
}

/// Elementwise binary operations with broadcasting over dimensions of size 1.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BinOp {
    /// a + b
    Add,
    /// a - b
    Sub,
    /// a * b
    Mul,
}

#[derive(Clone, Debug)]
enum Op {
    Leaf,
    /// `h [T, N, d_in] @ W_t + b_t` with theta `[T or 1, 1, P]`.
    Affine {
        h: Var,
        theta: Var,
        d_in: usize,
        d_out: usize,
    },
    /// dL/dtheta of an affine layer: `[h^T dp ; sum_n dp]` per task: `[T, 1, P]`.
    ParamGrad {
        h: Var,
        dp: Var,
    },
    /// `dp [T, N, d_out] @ W_t^T`: `[T, N, d_in]`.
    BackW {
        dp: Var,
        theta: Var,
        d_in: usize,
        d_out: usize,
    },
    Relu(Var),
    /// `x` where `p > 0`, else 0 (no gradient to `p`).
    MaskPos {
        x: Var,
        p: Var,
    },
    Tanh(Var),
    /// 1 - x^2.
    OneMinusSq(Var),
    Square(Var),
    Scale(Var, f64),
    Softplus(Var),
    Bin(BinOp, Var, Var),
    /// `[t, r, c]` -> `[t, 1, 1]`: sum over r and c divided by r.
    TaskMean(Var),
    /// `[t, r, c]` -> `[t, r, 1]`.
    SumLast(Var),
    /// `[t, r, c]` -> `[1, 1, 1]`.
    SumAll(Var),
    /// Last-dimension slice.
    Narrow {
        x: Var,
        start: usize,
    },
    /// Last-dimension concatenation.
    Concat(Var, Var),
    /// Same values, another shape.
    Reshape(Var),
    /// `z [t, 1, c]` -> `z W^T` `[t, 1, P]` for `W [1, P, c]`.
    WTimesRows {
        w: Var,
        z: Var,
    },
    /// `g [t, 1, P]` -> `g W` `[t, 1, c]`.
    GTimesW {
        w: Var,
        g: Var,
    },
}

struct Node<'a, R: Real> {
    value: Arr<'a, R>,
    op: Op,
    grad: bool,
}

/// The recorded computation.
pub struct Tape<'a, R: Real> {
    nodes: Vec<Node<'a, R>>,
}

impl<R: Real> Default for Tape<'_, R> {
    fn default() -> Self {
        Self { nodes: Vec::new() }
    }
}

/// Gradients of one backward pass, by node.
pub struct Grads<R: Real> {
    grads: Vec<Option<Vec<R>>>,
    factors: Vec<Option<Factors<R>>>,
}

impl<R: Real> Grads<R> {
    /// Takes the gradient of a leaf out (`None` when nothing reached it; the gradients of
    /// inner nodes are dropped during the backward pass).
    pub fn take(&mut self, v: Var) -> Option<Vec<R>> {
        self.grads[v.0].take()
    }

    /// Takes the gradient of a W^wt leaf out as its factors (only from
    /// [`Tape::backward_factored`]).
    pub(crate) fn take_factors(&mut self, v: Var) -> Option<Factors<R>> {
        self.factors.get_mut(v.0).and_then(Option::take)
    }
}

/// The gradient of a W^wt `[P, c]` as the sum of its stacked rank-one contributions:
/// `lhs^T rhs` for `lhs [k, P]`, `rhs [k, c]`. Written out it costs a pass over P x c values
/// that the optimiser then reads again; the optimiser can form its rows as it goes instead.
#[derive(Clone, Debug, PartialEq)]
pub struct Factors<R> {
    /// `[k, P]`.
    pub lhs: Vec<R>,
    /// `[k, c]`.
    pub rhs: Vec<R>,
    /// Contributions k.
    pub k: usize,
    /// Rows P of the gradient.
    pub p: usize,
    /// Columns c of the gradient.
    pub c: usize,
}

impl<R: Real> Factors<R> {
    /// The gradient written out, `[P, c]` row-major.
    pub fn dense(&self) -> Vec<R> {
        kernels::fresh_vec(self.p * self.c, |o| self.rows_into(o, (0, self.p)))
    }

    /// Rows `rows.0..rows.1` of the gradient into `out` (fresh or added to), the same values
    /// as those rows of [`Factors::dense`].
    pub(crate) fn rows_into(&self, out: Out<'_, R>, rows: (usize, usize)) {
        skinny::outer_sum_rows(out, &self.lhs, &self.rhs, self.k, self.p, self.c, rows);
    }

    /// Whether every entry of the gradient is finite: the factors are finite and small enough
    /// that no sum of k products can overflow.
    pub fn finite(&self) -> bool {
        let max = |v: &[R]| v.iter().fold(0.0f64, |m, x| m.max(x.to_f64().abs()));
        kernels::all_finite(&self.lhs)
            && kernels::all_finite(&self.rhs)
            && (self.k as f64) * max(&self.lhs) * max(&self.rhs) < R::max_finite() / 2.0
    }
}

fn bshape(a: [usize; 3], b: [usize; 3]) -> [usize; 3] {
    let mut s = [0; 3];
    for i in 0..3 {
        assert!(
            a[i] == b[i] || a[i] == 1 || b[i] == 1,
            "shapes {a:?} and {b:?} do not broadcast"
        );
        s[i] = a[i].max(b[i]);
    }
    s
}

/// Strides of `shape` read at the indices of a broadcast shape (0 where broadcast).
fn bstrides(shape: [usize; 3]) -> [usize; 3] {
    let full = [shape[1] * shape[2], shape[2], 1];
    [0, 1, 2].map(|i| if shape[i] == 1 { 0 } else { full[i] })
}

/// `f(a, b)` elementwise over the broadcast shape `out` (strides of 0 where a dimension is
/// broadcast), the last dimension in contiguous runs.
#[inline(always)]
fn broadcast<R: Real>(
    out: [usize; 3],
    (ta, tb): ([usize; 3], [usize; 3]),
    (av, bv): (&[R], &[R]),
    f: impl Fn(R, R) -> R,
) -> Vec<R> {
    let mut v = Vec::with_capacity(out.iter().product());
    for i in 0..out[0] {
        for j in 0..out[1] {
            let (ba, bb) = (i * ta[0] + j * ta[1], i * tb[0] + j * tb[1]);
            match (ta[2], tb[2]) {
                (1, 1) => v.extend(
                    av[ba..ba + out[2]]
                        .iter()
                        .zip(&bv[bb..bb + out[2]])
                        .map(|(&x, &y)| f(x, y)),
                ),
                (1, 0) => v.extend(av[ba..ba + out[2]].iter().map(|&x| f(x, bv[bb]))),
                (0, 1) => v.extend(bv[bb..bb + out[2]].iter().map(|&y| f(av[ba], y))),
                _ => v.extend((0..out[2]).map(|_| f(av[ba], bv[bb]))),
            }
        }
    }
    v
}

/// Adds `g` (of broadcast shape `out`) into `acc` (of shape `shape`), summing broadcast dims.
#[inline(always)]
fn reduce_into<R: Real>(acc: &mut [R], shape: [usize; 3], g: &[R], out: [usize; 3], sign: R) {
    let s = bstrides(shape);
    let mut i = 0;
    for a in 0..out[0] {
        for b in 0..out[1] {
            let base = a * s[0] + b * s[1];
            let row = &g[i..i + out[2]];
            if s[2] == 1 {
                for (d, v) in acc[base..base + out[2]].iter_mut().zip(row) {
                    *d += sign * *v;
                }
            } else {
                let mut sum = R::zero();
                for v in row {
                    sum += *v;
                }
                acc[base] += sign * sum;
            }
            i += out[2];
        }
    }
}

impl<'a, R: Real> Tape<'a, R> {
    /// An empty tape.
    pub fn new() -> Self {
        Self::default()
    }

    fn push(&mut self, value: Arr<'a, R>, op: Op, inputs: &[Var]) -> Var {
        let grad = inputs.iter().any(|v| self.nodes[v.0].grad);
        let op = if grad { op } else { Op::Leaf };
        self.nodes.push(Node { value, op, grad });
        Var(self.nodes.len() - 1)
    }

    /// A leaf; `grad` says whether gradients are wanted for it.
    pub(crate) fn leaf(&mut self, value: Arr<'a, R>, grad: bool) -> Var {
        self.nodes.push(Node {
            value,
            op: Op::Leaf,
            grad,
        });
        Var(self.nodes.len() - 1)
    }

    /// A constant leaf from owned values.
    pub fn constant(&mut self, shape: [usize; 3], data: Vec<R>) -> Var {
        self.leaf(Arr::owned(shape, data), false)
    }

    /// The shape of a node.
    pub fn shape(&self, v: Var) -> [usize; 3] {
        self.nodes[v.0].value.shape
    }

    /// The values of a node.
    pub fn value(&self, v: Var) -> &[R] {
        &self.nodes[v.0].value.data
    }

    /// The same values as a constant.
    pub fn detach(&mut self, v: Var) -> Var {
        if !self.nodes[v.0].grad {
            return v;
        }
        let value = self.nodes[v.0].value.clone();
        self.leaf(value, false)
    }

    /// `h @ W_t + b_t` of an affine layer with parameters theta = `[W (d_in x d_out) ; b]`.
    pub fn affine(&mut self, h: Var, theta: Var, d_in: usize, d_out: usize) -> Var {
        let [t, n, k] = self.shape(h);
        let tt = self.shape(theta)[0];
        assert_eq!(k, d_in, "affine input width");
        assert!(tt == 1 || tt == t, "affine task dims {t} and {tt}");
        let out = affine_values(self.value(h), self.value(theta), [t, tt, n], d_in, d_out);
        let op = Op::Affine {
            h,
            theta,
            d_in,
            d_out,
        };
        self.push(Arr::owned([t, n, d_out], out), op, &[h, theta])
    }

    /// dL/dtheta of an affine layer given its input `h` and dL/d(output) `dp`.
    pub fn param_grad(&mut self, h: Var, dp: Var) -> Var {
        let [t, n, d_in] = self.shape(h);
        let d_out = self.shape(dp)[2];
        assert_eq!(self.shape(dp), [t, n, d_out], "param_grad shapes");
        let p = d_in * d_out + d_out;
        let out = param_grad_values(self.value(h), self.value(dp), t, n, d_in);
        self.push(
            Arr::owned([t, 1, p], out),
            Op::ParamGrad { h, dp },
            &[h, dp],
        )
    }

    /// `dp @ W_t^T` (the gradient of an affine layer's input).
    pub(crate) fn back_w(&mut self, dp: Var, theta: Var, d_in: usize, d_out: usize) -> Var {
        let [t, n, k] = self.shape(dp);
        assert_eq!(k, d_out, "back_w width");
        let tt = self.shape(theta)[0];
        let (dv, th) = (self.value(dp), self.value(theta));
        let out = kernels::fresh_vec(t * n * d_in, |o| {
            back_w_into(o, dv, th, t, tt, n, d_in, d_out);
        });
        let op = Op::BackW {
            dp,
            theta,
            d_in,
            d_out,
        };
        self.push(Arr::owned([t, n, d_in], out), op, &[dp, theta])
    }

    fn unary(&mut self, x: Var, op: Op, f: impl Fn(R) -> R) -> Var {
        let xv = self.value(x);
        let v: Vec<R> = kernels::wide(
            #[inline(always)]
            || xv.iter().map(|&a| f(a)).collect(),
        );
        let shape = self.shape(x);
        self.push(Arr::owned(shape, v), op, &[x])
    }

    /// max(x, 0).
    pub fn relu(&mut self, x: Var) -> Var {
        self.unary(
            x,
            Op::Relu(x),
            |a| if a > R::zero() { a } else { R::zero() },
        )
    }

    /// tanh(x).
    pub fn tanh(&mut self, x: Var) -> Var {
        self.unary(x, Op::Tanh(x), R::tanh)
    }

    /// 1 - x^2.
    pub(crate) fn one_minus_sq(&mut self, x: Var) -> Var {
        self.unary(x, Op::OneMinusSq(x), |a| R::one() - a * a)
    }

    /// x^2.
    pub fn square(&mut self, x: Var) -> Var {
        self.unary(x, Op::Square(x), |a| a * a)
    }

    /// s x.
    pub fn scale(&mut self, x: Var, s: f64) -> Var {
        let sr = R::from_f64(s);
        self.unary(x, Op::Scale(x, s), move |a| a * sr)
    }

    /// ln(1 + e^x).
    pub fn softplus(&mut self, x: Var) -> Var {
        self.unary(x, Op::Softplus(x), R::softplus)
    }

    /// `x` where `p > 0`, else 0; `p` is read as a constant.
    pub(crate) fn mask_pos(&mut self, x: Var, p: Var) -> Var {
        assert_eq!(self.shape(x), self.shape(p), "mask shapes");
        let (xv, pv) = (self.value(x), self.value(p));
        let v: Vec<R> = kernels::wide(
            #[inline(always)]
            || {
                xv.iter()
                    .zip(pv)
                    .map(|(&a, &q)| if q > R::zero() { a } else { R::zero() })
                    .collect()
            },
        );
        let shape = self.shape(x);
        self.push(Arr::owned(shape, v), Op::MaskPos { x, p }, &[x])
    }

    /// Elementwise `a op b` with broadcasting.
    pub fn bin(&mut self, op: BinOp, a: Var, b: Var) -> Var {
        let (sa, sb) = (self.shape(a), self.shape(b));
        let out = bshape(sa, sb);
        let (ta, tb) = (bstrides(sa), bstrides(sb));
        let (av, bv) = (self.value(a), self.value(b));
        let v = kernels::wide(
            #[inline(always)]
            || match op {
                BinOp::Add => broadcast(out, (ta, tb), (av, bv), |x: R, y: R| x + y),
                BinOp::Sub => broadcast(out, (ta, tb), (av, bv), |x: R, y: R| x - y),
                BinOp::Mul => broadcast(out, (ta, tb), (av, bv), |x: R, y: R| x * y),
            },
        );
        self.push(Arr::owned(out, v), Op::Bin(op, a, b), &[a, b])
    }

    /// a + b.
    pub fn add(&mut self, a: Var, b: Var) -> Var {
        self.bin(BinOp::Add, a, b)
    }

    /// a - b.
    pub fn sub(&mut self, a: Var, b: Var) -> Var {
        self.bin(BinOp::Sub, a, b)
    }

    /// a * b.
    pub(crate) fn mul(&mut self, a: Var, b: Var) -> Var {
        self.bin(BinOp::Mul, a, b)
    }

    /// `[t, r, c]` -> `[t, 1, 1]`: the per-task mean over rows of the sum over columns.
    pub(crate) fn task_mean(&mut self, x: Var) -> Var {
        let [t, r, c] = self.shape(x);
        let xv = self.value(x);
        let inv = R::from_f64(1.0 / r as f64);
        let v: Vec<R> = (0..t)
            .map(|i| kernels::sum(&xv[i * r * c..(i + 1) * r * c]) * inv)
            .collect();
        self.push(Arr::owned([t, 1, 1], v), Op::TaskMean(x), &[x])
    }

    /// `[t, r, c]` -> `[t, r, 1]`.
    pub(crate) fn sum_last(&mut self, x: Var) -> Var {
        let [t, r, c] = self.shape(x);
        let v: Vec<R> = self.value(x).chunks(c).map(kernels::sum).collect();
        self.push(Arr::owned([t, r, 1], v), Op::SumLast(x), &[x])
    }

    /// The sum of every entry: `[1, 1, 1]`.
    pub(crate) fn sum_all(&mut self, x: Var) -> Var {
        let v = vec![kernels::sum(self.value(x))];
        self.push(Arr::owned([1, 1, 1], v), Op::SumAll(x), &[x])
    }

    /// Entries `start..start + len` of the last dimension.
    pub fn narrow(&mut self, x: Var, start: usize, len: usize) -> Var {
        let [t, r, c] = self.shape(x);
        assert!(start + len <= c, "narrow {start}+{len} of {c}");
        let mut v = Vec::with_capacity(t * r * len);
        for row in self.value(x).chunks_exact(c) {
            v.extend_from_slice(&row[start..start + len]);
        }
        self.push(Arr::owned([t, r, len], v), Op::Narrow { x, start }, &[x])
    }

    /// Concatenation along the last dimension.
    pub fn concat(&mut self, a: Var, b: Var) -> Var {
        let ([t, r, ca], [tb, rb, cb]) = (self.shape(a), self.shape(b));
        assert_eq!((t, r), (tb, rb), "concat shapes");
        let mut v = Vec::with_capacity(t * r * (ca + cb));
        for (x, y) in self.value(a).chunks(ca).zip(self.value(b).chunks(cb)) {
            v.extend_from_slice(x);
            v.extend_from_slice(y);
        }
        self.push(Arr::owned([t, r, ca + cb], v), Op::Concat(a, b), &[a, b])
    }

    /// The same values under another shape of the same size.
    pub fn reshape(&mut self, x: Var, shape: [usize; 3]) -> Var {
        assert_eq!(
            shape.iter().product::<usize>(),
            self.value(x).len(),
            "reshape size"
        );
        let v = self.value(x).to_vec();
        self.push(Arr::owned(shape, v), Op::Reshape(x), &[x])
    }

    /// `z W^T` for `W [1, P, c]` and rows `z [t, 1, c]`: `[t, 1, P]`.
    pub(crate) fn w_times_rows(&mut self, w: Var, z: Var) -> Var {
        let [_, p, c] = self.shape(w);
        let t = self.shape(z)[0];
        assert_eq!(self.shape(z), [t, 1, c], "w_times_rows shapes");
        let out = w_times_rows_values(self.value(w), self.value(z), t, p, c);
        self.push(Arr::owned([t, 1, p], out), Op::WTimesRows { w, z }, &[w, z])
    }

    /// [`Tape::w_times_rows`] for one row `z [1, 1, c]` whose product `W z` (`[P]`) is
    /// already known: the node takes `wz` as its value, and its backward pass is the same.
    pub(crate) fn w_times_row_known(&mut self, w: Var, z: Var, wz: &'a [R]) -> Var {
        let [_, p, c] = self.shape(w);
        assert_eq!(self.shape(z), [1, 1, c], "w_times_row_known shapes");
        let value = Arr::borrowed([1, 1, p], wz);
        self.push(value, Op::WTimesRows { w, z }, &[w, z])
    }

    /// `g W` for `W [1, P, c]` and rows `g [t, 1, P]`: `[t, 1, c]`.
    pub(crate) fn g_times_w(&mut self, w: Var, g: Var) -> Var {
        let [_, p, c] = self.shape(w);
        let t = self.shape(g)[0];
        assert_eq!(self.shape(g), [t, 1, p], "g_times_w shapes");
        let out = g_times_w_values(self.value(w), self.value(g), t, p, c);
        self.push(Arr::owned([t, 1, c], out), Op::GTimesW { w, g }, &[w, g])
    }

    /// Gradients of the scalar `out` (`[1, 1, 1]`) with respect to every node.
    pub fn backward(&self, out: Var) -> Grads<R> {
        self.backward_with(out, false)
    }

    /// As [`Tape::backward`], with the gradients of the W^wt leaves that only the W^wt
    /// products reach kept as [`Factors`].
    pub(crate) fn backward_factored(&self, out: Var) -> Grads<R> {
        self.backward_with(out, true)
    }

    fn backward_with(&self, out: Var, factored: bool) -> Grads<R> {
        assert_eq!(self.shape(out), [1, 1, 1], "backward from a scalar");
        let mut grads: Vec<Option<Vec<R>>> = (0..self.nodes.len()).map(|_| None).collect();
        grads[out.0] = Some(vec![R::one()]);
        let mut deferred = Vec::new();
        // The elementwise loops of the backward pass on AVX2 where the CPU has it.
        kernels::wide(
            #[inline(always)]
            || {
                for i in (0..=out.0).rev() {
                    let node = &self.nodes[i];
                    if !node.grad || matches!(node.op, Op::Leaf) {
                        continue;
                    }
                    let Some(g) = grads[i].take() else { continue };
                    self.backward_node(node, &g, &mut grads, &mut deferred);
                    // Only leaves' gradients are read afterwards.
                    drop(g);
                }
            },
        );
        let mut factors = Vec::new();
        if factored {
            factors = (0..self.nodes.len()).map(|_| None).collect();
        }
        self.flush_deferred(deferred, &mut grads, &mut factors);
        Grads { grads, factors }
    }

    /// The W^wt gradients, each one product of all its stacked contributions: `dW += sum_i
    /// L_i^T R_i` as one pass over dW instead of one per contribution; kept as factors where
    /// `factors` has a slot for the leaf and no other gradient reached it.
    fn flush_deferred(
        &self,
        deferred: Vec<Deferred<R>>,
        grads: &mut [Option<Vec<R>>],
        factors: &mut [Option<Factors<R>>],
    ) {
        let mut order: Vec<Var> = Vec::new();
        for d in &deferred {
            if !order.contains(&d.w) {
                order.push(d.w);
            }
        }
        for w in order {
            let [_, p, c] = self.shape(w);
            let (mut lhs, mut rhs, mut k) = (Vec::new(), Vec::new(), 0);
            for d in deferred.iter().filter(|d| d.w == w) {
                lhs.extend_from_slice(&d.lhs);
                rhs.extend_from_slice(&d.rhs);
                k += d.rows;
            }
            let f = Factors { lhs, rhs, k, p, c };
            match factors.get_mut(w.0) {
                Some(slot) if grads[w.0].is_none() => *slot = Some(f),
                _ => self.give(grads, w, |o| f.rows_into(o, (0, p))),
            }
        }
    }

    /// Adds a contribution to the gradient of `v` through a kernel that writes an [`Out`].
    #[inline(always)]
    fn give(&self, grads: &mut [Option<Vec<R>>], v: Var, f: impl FnOnce(Out<'_, R>)) {
        if !self.nodes[v.0].grad {
            return;
        }
        match &mut grads[v.0] {
            Some(buf) => f(Out::Add(buf)),
            slot @ None => {
                let n = self.nodes[v.0].value.data.len();
                *slot = Some(kernels::fresh_vec(n, f));
            }
        }
    }

    /// Adds an elementwise contribution (one value per entry of `v`).
    #[inline(always)]
    fn give_iter(&self, grads: &mut [Option<Vec<R>>], v: Var, it: impl Iterator<Item = R>) {
        if !self.nodes[v.0].grad {
            return;
        }
        match &mut grads[v.0] {
            Some(buf) => buf.iter_mut().zip(it).for_each(|(d, x)| *d += x),
            slot @ None => {
                // Sized up front: the iterators are often flattened, whose `collect` would
                // grow the vector step by step.
                let mut buf = Vec::with_capacity(self.nodes[v.0].value.data.len());
                buf.extend(it);
                *slot = Some(buf);
            }
        }
    }

    fn acc<'g>(&self, grads: &'g mut [Option<Vec<R>>], v: Var) -> Option<&'g mut Vec<R>> {
        if !self.nodes[v.0].grad {
            return None;
        }
        let n = self.nodes[v.0].value.data.len();
        Some(grads[v.0].get_or_insert_with(|| vec![R::zero(); n]))
    }

    #[inline(always)]
    fn backward_node(
        &self,
        node: &Node<'a, R>,
        g: &[R],
        grads: &mut [Option<Vec<R>>],
        deferred: &mut Vec<Deferred<R>>,
    ) {
        let out_shape = node.value.shape;
        let zero = R::zero();
        match node.op {
            Op::Leaf => {}
            Op::Affine {
                h,
                theta,
                d_in,
                d_out,
            } => {
                let [t, n, _] = out_shape;
                let tt = self.shape(theta)[0];
                let th = self.value(theta);
                self.give(grads, h, |o| back_w_into(o, g, th, t, tt, n, d_in, d_out));
                let hv = self.value(h);
                self.give(grads, theta, |o| {
                    param_grad_into(o, hv, g, t, tt, n, d_in, d_out)
                });
            }
            Op::ParamGrad { h, dp } => {
                let [t, n, d_in] = self.shape(h);
                let d_out = self.shape(dp)[2];
                let p = d_in * d_out + d_out;
                let (hv, dv) = (self.value(h), self.value(dp));
                // dh = dp @ G_W^T, ddp = h @ G_W + G_b (G is per task)
                self.give(grads, h, |o| back_w_into(o, dv, g, t, t, n, d_in, d_out));
                self.give(grads, dp, |mut o| {
                    for b in Block::all(t, t) {
                        kernels::affine(
                            b.out(&mut o, n * d_out),
                            b.of(hv, n * d_in),
                            b.param(g, p),
                            n,
                            d_in,
                            d_out,
                        );
                    }
                });
            }
            Op::BackW {
                dp,
                theta,
                d_in,
                d_out,
            } => {
                let [t, n, _] = out_shape;
                let tt = self.shape(theta)[0];
                let p = d_in * d_out + d_out;
                let th = self.value(theta);
                let dv = self.value(dp);
                let blocks = Block::all(t, tt);
                self.give(grads, dp, |mut o| {
                    for b in &blocks {
                        kernels::times_w(
                            b.out(&mut o, n * d_out),
                            b.of(g, n * d_in),
                            &b.param(th, p)[..d_in * d_out],
                            b.tasks * n,
                            d_in,
                            d_out,
                        );
                    }
                });
                // dW = G^T dp (summed over tasks when W is shared); no gradient to b.
                if let Some(dth) = self.acc(grads, theta) {
                    for b in &blocks {
                        let w = b.param * p..b.param * p + d_in * d_out;
                        kernels::at_b(
                            Out::Add(&mut dth[w]),
                            b.of(g, n * d_in),
                            b.of(dv, n * d_out),
                            b.tasks * n,
                            d_in,
                            d_out,
                        );
                    }
                }
            }
            Op::Relu(x) | Op::MaskPos { x, p: _ } => {
                let mask = match node.op {
                    Op::MaskPos { p, .. } => self.value(p),
                    _ => self.value(x),
                };
                let it = g
                    .iter()
                    .zip(mask)
                    .map(|(&gv, &a)| if a > zero { gv } else { zero });
                self.give_iter(grads, x, it);
            }
            Op::Tanh(x) => {
                let y = &node.value.data;
                let it = g
                    .iter()
                    .zip(y.iter())
                    .map(|(&gv, &yv)| gv * (R::one() - yv * yv));
                self.give_iter(grads, x, it);
            }
            Op::OneMinusSq(x) | Op::Square(x) => {
                let s = R::from_f64(if matches!(node.op, Op::Square(_)) {
                    2.0
                } else {
                    -2.0
                });
                let it = g.iter().zip(self.value(x)).map(|(&gv, &a)| s * a * gv);
                self.give_iter(grads, x, it);
            }
            Op::Scale(x, s) => {
                let s = R::from_f64(s);
                self.give_iter(grads, x, g.iter().map(|&gv| s * gv));
            }
            Op::Softplus(x) => {
                let it = g
                    .iter()
                    .zip(self.value(x))
                    .map(|(&gv, &a)| gv * R::sigmoid(a));
                self.give_iter(grads, x, it);
            }
            Op::Bin(op, a, b) => {
                let (sa, sb) = (self.shape(a), self.shape(b));
                let sign_b = if op == BinOp::Sub {
                    -R::one()
                } else {
                    R::one()
                };
                for (x, sx, y, sy, sign) in [(a, sa, b, sb, R::one()), (b, sb, a, sa, sign_b)] {
                    if !self.nodes[x.0].grad {
                        continue;
                    }
                    let yv = self.value(y);
                    match (op, sx == out_shape, sy == out_shape) {
                        (BinOp::Mul, true, true) => {
                            let it = g.iter().zip(yv).map(|(&gv, &w)| gv * w);
                            self.give_iter(grads, x, it);
                        }
                        (BinOp::Add | BinOp::Sub, true, _) => {
                            self.give_iter(grads, x, g.iter().map(|&gv| sign * gv));
                        }
                        (BinOp::Mul, _, _) => {
                            let prod = broadcast_mul(g, out_shape, yv, sy);
                            if let Some(d) = self.acc(grads, x) {
                                reduce_into(d, sx, &prod, out_shape, R::one());
                            }
                        }
                        (BinOp::Add | BinOp::Sub, false, _) => {
                            if let Some(d) = self.acc(grads, x) {
                                reduce_into(d, sx, g, out_shape, sign);
                            }
                        }
                    }
                }
            }
            Op::TaskMean(x) => {
                let [_, r, c] = self.shape(x);
                let inv = R::from_f64(1.0 / r as f64);
                let it = g
                    .iter()
                    .flat_map(|&gv| std::iter::repeat_n(gv * inv, r * c));
                self.give_iter(grads, x, it);
            }
            Op::SumLast(x) => {
                let c = self.shape(x)[2];
                let it = g.iter().flat_map(|&gv| std::iter::repeat_n(gv, c));
                self.give_iter(grads, x, it);
            }
            Op::SumAll(x) => {
                let n = self.value(x).len();
                self.give_iter(grads, x, std::iter::repeat_n(g[0], n));
            }
            Op::Narrow { x, start } => {
                let c = self.shape(x)[2];
                let len = out_shape[2];
                if let Some(d) = self.acc(grads, x) {
                    for (row, gr) in d.chunks_mut(c).zip(g.chunks(len)) {
                        for (v, &gv) in row[start..start + len].iter_mut().zip(gr) {
                            *v += gv;
                        }
                    }
                }
            }
            Op::Concat(a, b) => {
                let (ca, cb) = (self.shape(a)[2], self.shape(b)[2]);
                for (x, off, c) in [(a, 0, ca), (b, ca, cb)] {
                    let it = g
                        .chunks(ca + cb)
                        .flat_map(|row| row[off..off + c].iter().copied());
                    self.give_iter(grads, x, it);
                }
            }
            Op::Reshape(x) => self.give_iter(grads, x, g.iter().copied()),
            Op::WTimesRows { w, z } => {
                let [_, p, c] = self.shape(w);
                let t = out_shape[0];
                let wv = self.value(w);
                self.give(grads, z, |o| skinny::rows_times_w(o, g, wv, t, p, c));
                if self.nodes[w.0].grad {
                    // dW += G^T [P, t] @ Z [t, c]
                    deferred.push(Deferred {
                        w,
                        lhs: g.to_vec(),
                        rhs: self.value(z).to_vec(),
                        rows: t,
                    });
                }
            }
            Op::GTimesW { w, g: gin } => {
                let [_, p, c] = self.shape(w);
                let t = out_shape[0];
                let wv = self.value(w);
                self.give(grads, gin, |o| skinny::rows_times_wt(o, g, wv, t, p, c));
                if self.nodes[w.0].grad {
                    // dW += g^T [P, t] @ G [t, c]
                    deferred.push(Deferred {
                        w,
                        lhs: self.value(gin).to_vec(),
                        rhs: g.to_vec(),
                        rows: t,
                    });
                }
            }
        }
    }
}

/// A contribution `lhs^T rhs` (`[rows, P]^T [rows, c]`) to the gradient of a W^wt leaf.
struct Deferred<R> {
    w: Var,
    lhs: Vec<R>,
    rhs: Vec<R>,
    rows: usize,
}

/// The calls a layer kernel makes over `t` tasks of `n` rows: one call over all rows when the
/// layer's parameters are shared (`tt == 1`), else one call per task with its own parameters.
#[derive(Clone, Copy)]
struct Block {
    /// First task.
    first: usize,
    /// Number of tasks.
    tasks: usize,
    /// Index of the parameters (theta) the call uses.
    param: usize,
}

impl Block {
    fn all(t: usize, tt: usize) -> Vec<Block> {
        if tt == 1 {
            vec![Block {
                first: 0,
                tasks: t,
                param: 0,
            }]
        } else {
            (0..t)
                .map(|i| Block {
                    first: i,
                    tasks: 1,
                    param: i,
                })
                .collect()
        }
    }

    /// This block's part of per-task data of `len` values per task.
    fn of<'x, R>(&self, x: &'x [R], len: usize) -> &'x [R] {
        &x[self.first * len..(self.first + self.tasks) * len]
    }

    /// This block's part of a destination of `len` values per task.
    fn out<'o, R: Real>(&self, out: &'o mut Out<'_, R>, len: usize) -> Out<'o, R> {
        out.slice(self.first * len, (self.first + self.tasks) * len)
    }

    /// This block's parameters (`len` values each).
    fn param<'x, R>(&self, x: &'x [R], len: usize) -> &'x [R] {
        &x[self.param * len..(self.param + 1) * len]
    }
}

/// `out [t, n, d_in] (+)= dp [t, n, d_out] @ W_t^T` for thetas `[tt, 1, P]`.
#[allow(clippy::too_many_arguments)]
fn back_w_into<R: Real>(
    mut out: Out<'_, R>,
    dp: &[R],
    th: &[R],
    t: usize,
    tt: usize,
    n: usize,
    d_in: usize,
    d_out: usize,
) {
    let p = d_in * d_out + d_out;
    for b in Block::all(t, tt) {
        kernels::times_wt(
            b.out(&mut out, n * d_in),
            b.of(dp, n * d_out),
            &b.param(th, p)[..d_in * d_out],
            b.tasks * n,
            d_in,
            d_out,
        );
    }
}

/// `h @ W_t + b_t` (`[t, n, d_out]` values) of an affine layer for `h [t, n, d_in]` and
/// thetas `[tt, 1, P]` (`tt` 1, shared by the tasks, or t), as [`Tape::affine`] computes it.
pub(crate) fn affine_values<R: Real>(
    h: &[R],
    theta: &[R],
    [t, tt, n]: [usize; 3],
    d_in: usize,
    d_out: usize,
) -> Vec<R> {
    let p = d_in * d_out + d_out;
    assert!(tt == 1 || tt == t, "affine task dims {t} and {tt}");
    assert_eq!(h.len(), t * n * d_in, "affine input");
    assert_eq!(theta.len(), tt * p, "affine parameters");
    kernels::fresh_vec(t * n * d_out, |mut o| {
        for b in Block::all(t, tt) {
            kernels::affine(
                b.out(&mut o, n * d_out),
                b.of(h, n * d_in),
                b.param(theta, p),
                b.tasks * n,
                d_in,
                d_out,
            );
        }
    })
}

/// `[h^T dp ; sum dp]` per task (`[t, 1, P]` values) for `h [t, n, d_in]`, `dp [t, n, d_out]`,
/// as [`Tape::param_grad`] computes it.
pub(crate) fn param_grad_values<R: Real>(
    h: &[R],
    dp: &[R],
    t: usize,
    n: usize,
    d_in: usize,
) -> Vec<R> {
    let d_out = dp.len() / (t * n).max(1);
    assert_eq!(h.len(), t * n * d_in, "param_grad_values input");
    assert_eq!(dp.len(), t * n * d_out, "param_grad_values gradient");
    let p = d_in * d_out + d_out;
    kernels::fresh_vec(t * p, |o| param_grad_into(o, h, dp, t, t, n, d_in, d_out))
}

/// `z W^T` (`[t, P]` values) for `W [P, c]` and rows `z [t, c]`, as [`Tape::w_times_rows`]
/// computes it.
pub(crate) fn w_times_rows_values<R: Real>(
    w: &[R],
    z: &[R],
    t: usize,
    p: usize,
    c: usize,
) -> Vec<R> {
    kernels::fresh_vec(t * p, |o| skinny::rows_times_wt(o, z, w, t, p, c))
}

/// `g W` (`[t, c]` values) for `W [P, c]` and rows `g [t, P]`, as [`Tape::g_times_w`]
/// computes it.
pub(crate) fn g_times_w_values<R: Real>(w: &[R], g: &[R], t: usize, p: usize, c: usize) -> Vec<R> {
    kernels::fresh_vec(t * c, |o| skinny::rows_times_w(o, g, w, t, p, c))
}

/// `out [tt, 1, P] (+)= [h^T dp ; sum dp]` per task, summed over tasks when `tt == 1`.
#[allow(clippy::too_many_arguments)]
fn param_grad_into<R: Real>(
    mut out: Out<'_, R>,
    h: &[R],
    dp: &[R],
    t: usize,
    tt: usize,
    n: usize,
    d_in: usize,
    d_out: usize,
) {
    let p = d_in * d_out + d_out;
    for b in Block::all(t, tt) {
        kernels::param_grad(
            out.slice(b.param * p, (b.param + 1) * p),
            b.of(h, n * d_in),
            b.of(dp, n * d_out),
            b.tasks * n,
            d_in,
            d_out,
        );
    }
}

/// `g * y` where `y` (of shape `sy`) broadcasts to `out`.
#[inline(always)]
fn broadcast_mul<R: Real>(g: &[R], out: [usize; 3], y: &[R], sy: [usize; 3]) -> Vec<R> {
    let s = bstrides(sy);
    let mut v = Vec::with_capacity(g.len());
    let mut i = 0;
    for a in 0..out[0] {
        for b in 0..out[1] {
            let base = a * s[0] + b * s[1];
            let row = &g[i..i + out[2]];
            if s[2] == 1 {
                v.extend(
                    row.iter()
                        .zip(&y[base..base + out[2]])
                        .map(|(&x, &w)| x * w),
                );
            } else {
                v.extend(row.iter().map(|&x| x * y[base]));
            }
            i += out[2];
        }
    }
    v
}
