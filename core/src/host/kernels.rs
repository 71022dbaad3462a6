//! Dense kernels on row-major host slices: the matrix products of the host engine (through the
//! `gemm` crate, which picks AVX-512 / AVX2 / NEON kernels at run time, and in wasm with SIMD
//! through [`super::simd4`]) and the scalar type they work in.

use std::any::TypeId;
use std::fmt::Debug;
use std::mem::MaybeUninit;

use super::skinny::{as_f32, as_f32_mut};
use std::ops::{Add, AddAssign, Div, Mul, Neg, Sub, SubAssign};

/// The floating-point types of the host engine: `f32` for training and adaptation, `f64` for
/// the finite-difference checks.
pub trait Real:
    Copy
    + Debug
    + Default
    + PartialOrd
    + Send
    + Sync
    + 'static
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + AddAssign
    + SubAssign
{
    /// From f64 (rounded).
    fn from_f64(v: f64) -> Self;
    /// To f64.
    fn to_f64(self) -> f64;
    /// 0.
    fn zero() -> Self {
        Self::from_f64(0.0)
    }
    /// 1.
    fn one() -> Self {
        Self::from_f64(1.0)
    }
    /// tanh.
    fn tanh(self) -> Self;
    /// e^x.
    fn exp(self) -> Self;
    /// ln(1 + e^x), computed stably.
    fn softplus(self) -> Self;
    /// 1 / (1 + e^-x).
    fn sigmoid(self) -> Self;
    /// Square root.
    fn sqrt(self) -> Self;
    /// Natural logarithm.
    fn ln(self) -> Self;
    /// Neither infinite nor NaN.
    fn finite(self) -> bool;
    /// The largest finite value, as f64.
    fn max_finite() -> f64;
}

/// Runs `f` compiled for AVX2 and FMA where the CPU has them (checked at run time; the crate
/// itself is compiled for baseline x86-64, SSE2), so that the elementwise loops it inlines
/// work on eight f32 values at a time instead of four. Every operation is the same IEEE
/// operation either way (the compiler does not fuse a multiply and an add on its own), so the
/// results are the same.
#[inline(always)]
pub fn wide<T>(f: impl FnOnce() -> T) -> T {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx2,fma")]
        unsafe fn on_avx2<T>(f: impl FnOnce() -> T) -> T {
            f()
        }
        if has_avx2_fma() {
            // SAFETY: the CPU has the features the function is compiled for.
            return unsafe { on_avx2(f) };
        }
    }
    f()
}

/// Whether the CPU has AVX2 and FMA (cached by the standard library): where [`wide`] and
/// the kernels of [`super::skinny`] run on them.
#[cfg(target_arch = "x86_64")]
pub fn has_avx2_fma() -> bool {
    std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
}

/// Whether every value is finite (chunks of branch-free checks, which vectorise).
pub fn all_finite<R: Real>(v: &[R]) -> bool {
    v.chunks(256)
        .all(|c| c.iter().fold(true, |ok, x| ok & x.finite()))
}

macro_rules! real {
    ($t:ty) => {
        impl Real for $t {
            fn from_f64(v: f64) -> Self {
                v as $t
            }
            fn to_f64(self) -> f64 {
                self as f64
            }
            fn tanh(self) -> Self {
                <$t>::tanh(self)
            }
            fn exp(self) -> Self {
                <$t>::exp(self)
            }
            fn softplus(self) -> Self {
                self.max(0.0) + (-self.abs()).exp().ln_1p()
            }
            fn sigmoid(self) -> Self {
                1.0 / (1.0 + (-self).exp())
            }
            fn sqrt(self) -> Self {
                <$t>::sqrt(self)
            }
            fn ln(self) -> Self {
                <$t>::ln(self)
            }
            fn finite(self) -> bool {
                self.is_finite()
            }
            fn max_finite() -> f64 {
                <$t>::MAX as f64
            }
        }
    };
}
real!(f32);
real!(f64);

/// Where a kernel writes: fresh storage that it overwrites completely, or initialised values
/// that it adds to.
pub enum Out<'o, R> {
    /// Uninitialised storage, overwritten.
    Fresh(&'o mut [MaybeUninit<R>]),
    /// Initialised values, added to.
    Add(&'o mut [R]),
}

impl<'o, R: Real> Out<'o, R> {
    /// The destination split into entries `..mid` and `mid..`.
    pub fn split_at(self, mid: usize) -> (Out<'o, R>, Out<'o, R>) {
        match self {
            Out::Fresh(s) => {
                let (a, b) = s.split_at_mut(mid);
                (Out::Fresh(a), Out::Fresh(b))
            }
            Out::Add(s) => {
                let (a, b) = s.split_at_mut(mid);
                (Out::Add(a), Out::Add(b))
            }
        }
    }
}

impl<R: Real> Out<'_, R> {
    /// Entries `start..end` of the destination.
    pub fn slice(&mut self, start: usize, end: usize) -> Out<'_, R> {
        match self {
            Out::Fresh(s) => Out::Fresh(&mut s[start..end]),
            Out::Add(s) => Out::Add(&mut s[start..end]),
        }
    }

    /// Entries of the destination.
    pub(crate) fn len(&self) -> usize {
        match self {
            Out::Fresh(s) => s.len(),
            Out::Add(s) => s.len(),
        }
    }

    fn ptr(&mut self) -> (*mut R, bool) {
        match self {
            Out::Fresh(s) => (s.as_mut_ptr().cast(), false),
            Out::Add(s) => (s.as_mut_ptr(), true),
        }
    }

    /// Writes (fresh) or adds (initialised) `f(i)` at every index.
    pub fn put(&mut self, f: impl Fn(usize) -> R) {
        match self {
            Out::Fresh(s) => s.iter_mut().enumerate().for_each(|(i, v)| {
                v.write(f(i));
            }),
            Out::Add(s) => s.iter_mut().enumerate().for_each(|(i, v)| *v += f(i)),
        }
    }
}

/// A vector of `n` values written by `init`, which must write every entry (every kernel given
/// an [`Out::Fresh`] does), so no time goes into zeroing memory that is overwritten anyway.
pub fn fresh_vec<R: Real>(n: usize, init: impl FnOnce(Out<'_, R>)) -> Vec<R> {
    let mut v = Vec::with_capacity(n);
    init(Out::Fresh(&mut v.spare_capacity_mut()[..n]));
    // SAFETY: `init` wrote all n entries (the contract of `Out::Fresh`).
    unsafe { v.set_len(n) };
    v
}

/// Multiply-adds from which a product is done as two halves of its rows (see
/// [`super::parallel`]), and the fewest rows a half has: 48, so that the weight gradient
/// `x^T dp` of a layer 100 wide (100 rows) is done as two halves of 50 (in adaptation the
/// other core is otherwise idle while it runs).
const SPLIT_MACS: usize = 1 << 20;
const SPLIT_MIN_ROWS: usize = 48;

/// `dst [m, n] (+)= lhs [m, k] @ rhs [k, n]` with explicit (row, column) strides of lhs and
/// rhs. A large product is done as two halves of the rows of dst, which the other core takes
/// when it is free; the halves depend on the sizes alone, so the result does not depend on
/// where they ran.
#[allow(clippy::too_many_arguments)]
fn gemm<R: Real>(
    dst: Out<'_, R>,
    m: usize,
    n: usize,
    k: usize,
    lhs: &[R],
    lhs_strides: (usize, usize),
    rhs: &[R],
    rhs_strides: (usize, usize),
) {
    if m >= 2 * SPLIT_MIN_ROWS && m * n * k >= SPLIT_MACS {
        assert!(dst.len() >= m * n, "gemm destination too small");
        let mid = m / 2;
        let (top, bottom) = dst.split_at(mid * n);
        let rest = &lhs[(mid * lhs_strides.0).min(lhs.len())..];
        super::parallel::join(
            || gemm(top, mid, n, k, lhs, lhs_strides, rhs, rhs_strides),
            || gemm(bottom, m - mid, n, k, rest, lhs_strides, rhs, rhs_strides),
        );
        return;
    }
    gemm_on_one_core(dst, m, n, k, lhs, lhs_strides, rhs, rhs_strides);
}

/// The fewest rows of a product that [`super::simd4::gemm`] does in wasm: products of fewer
/// rows are the skinny products with W^wt (one row per task), for which the `gemm` crate's
/// matrix-vector path reads W^wt once, where the register blocks of 4 rows would read it in
/// panels.
const SIMD4_MIN_ROWS: usize = 8;

#[allow(clippy::too_many_arguments)]
fn gemm_on_one_core<R: Real>(
    mut dst: Out<'_, R>,
    m: usize,
    n: usize,
    k: usize,
    lhs: &[R],
    (lhs_rs, lhs_cs): (usize, usize),
    rhs: &[R],
    (rhs_rs, rhs_cs): (usize, usize),
) {
    assert!(dst.len() >= m * n, "gemm destination too small");
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        dst.slice(0, m * n).put(|_| R::zero());
        return;
    }
    if super::simd4::IN_USE && m >= SIMD4_MIN_ROWS && TypeId::of::<R>() == TypeId::of::<f32>() {
        let dst = match dst {
            // SAFETY: R is f32 (checked), so the storage is f32 storage.
            Out::Fresh(s) => {
                Out::Fresh(unsafe { &mut *(std::ptr::from_mut(s) as *mut [MaybeUninit<f32>]) })
            }
            Out::Add(s) => Out::Add(as_f32_mut(s)),
        };
        let (lhs, rhs) = (as_f32(lhs), as_f32(rhs));
        super::simd4::gemm(dst, m, n, k, lhs, (lhs_rs, lhs_cs), rhs, (rhs_rs, rhs_cs));
        return;
    }
    let last = |rs: usize, cs: usize, rows: usize, cols: usize| (rows - 1) * rs + (cols - 1) * cs;
    assert!(lhs.len() > last(lhs_rs, lhs_cs, m, k), "gemm lhs too small");
    assert!(rhs.len() > last(rhs_rs, rhs_cs, k, n), "gemm rhs too small");
    let (ptr, acc) = dst.ptr();
    // SAFETY: the asserts above keep every index the strides reach inside the slices; dst does
    // not alias lhs or rhs (a unique borrow and two shared ones); with `acc == false` gemm
    // only writes dst (read_dst = false), so uninitialised storage is never read.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            ptr,
            1,
            n as isize,
            acc,
            lhs.as_ptr(),
            lhs_cs as isize,
            lhs_rs as isize,
            rhs.as_ptr(),
            rhs_cs as isize,
            rhs_rs as isize,
            R::one(),
            R::one(),
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// `out [m, a] (+)= x [m, b] @ w^T` for `w [a, b]`.
pub fn times_wt<R: Real>(out: Out<'_, R>, x: &[R], w: &[R], m: usize, a: usize, b: usize) {
    gemm(out, m, a, b, x, (b, 1), w, (1, b));
}

/// `out [m, b] (+)= x [m, a] @ w` for `w [a, b]`.
pub fn times_w<R: Real>(out: Out<'_, R>, x: &[R], w: &[R], m: usize, a: usize, b: usize) {
    gemm(out, m, b, a, x, (a, 1), w, (b, 1));
}

/// `out [a, b] (+)= x^T @ y` for `x [m, a]`, `y [m, b]`.
pub fn at_b<R: Real>(out: Out<'_, R>, x: &[R], y: &[R], m: usize, a: usize, b: usize) {
    gemm(out, a, b, m, x, (1, a), y, (b, 1));
}

/// Rows `rows.0..rows.1` of `x^T @ y` (`x [m, a]`, `y [m, b]`) into `out`.
pub fn at_b_rows<R: Real>(
    out: Out<'_, R>,
    x: &[R],
    y: &[R],
    m: usize,
    a: usize,
    b: usize,
    rows: (usize, usize),
) {
    let (q0, q1) = rows;
    if q0 == q1 {
        return;
    }
    gemm(out, q1 - q0, b, m, &x[q0..], (1, a), y, (b, 1));
}

/// `out [m, d_out] (+)= h [m, d_in] @ W + b` for theta = `[W (d_in x d_out) ; b]`.
pub fn affine<R: Real>(
    mut out: Out<'_, R>,
    h: &[R],
    theta: &[R],
    m: usize,
    d_in: usize,
    d_out: usize,
) {
    let (w, b) = theta.split_at(d_in * d_out);
    times_w(out.slice(0, m * d_out), h, w, m, d_in, d_out);
    let s: &mut [R] = match out {
        Out::Add(s) => s,
        // SAFETY: the product above wrote every entry.
        Out::Fresh(s) => unsafe { &mut *(std::ptr::from_mut::<[MaybeUninit<R>]>(s) as *mut [R]) },
    };
    add_bias(s, b, d_out);
}

fn add_bias<R: Real>(out: &mut [R], b: &[R], d_out: usize) {
    for row in out.chunks_exact_mut(d_out) {
        for (o, &v) in row.iter_mut().zip(b) {
            *o += v;
        }
    }
}

/// `out [P] (+)= [h^T dp ; sum over rows of dp]`, the gradient of an affine layer's theta.
pub fn param_grad<R: Real>(
    mut out: Out<'_, R>,
    h: &[R],
    dp: &[R],
    m: usize,
    d_in: usize,
    d_out: usize,
) {
    let nw = d_in * d_out;
    at_b(out.slice(0, nw), h, dp, m, d_in, d_out);
    let mut sums = vec![R::zero(); d_out];
    wide(
        #[inline(always)]
        || {
            for row in dp.chunks_exact(d_out).take(m) {
                for (o, &v) in sums.iter_mut().zip(row) {
                    *o += v;
                }
            }
        },
    );
    out.slice(nw, nw + d_out).put(|i| sums[i]);
}

/// Sum of a slice.
pub fn sum<R: Real>(x: &[R]) -> R {
    let mut s = R::zero();
    for &v in x {
        s += v;
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(x: &[f64], y: &[f64], m: usize, k: usize, n: usize) -> Vec<f64> {
        let mut o = vec![0.0; m * n];
        for i in 0..m {
            for j in 0..n {
                for l in 0..k {
                    o[i * n + j] += x[i * k + l] * y[l * n + j];
                }
            }
        }
        o
    }

    fn transpose(x: &[f64], r: usize, c: usize) -> Vec<f64> {
        let mut o = vec![0.0; r * c];
        for i in 0..r {
            for j in 0..c {
                o[j * r + i] = x[i * c + j];
            }
        }
        o
    }

    /// A product large enough to be done as two halves (on the pool, so both cores may take
    /// one) equals the naive product, fresh and accumulating.
    #[test]
    fn split_products_match_naive() {
        let (m, k, n) = (300, 70, 90);
        let x: Vec<f64> = (0..m * k).map(|i| (i as f64 * 0.37).sin()).collect();
        let w: Vec<f64> = (0..k * n).map(|i| (i as f64 * 0.7).sin()).collect();
        let want = naive(&x, &w, m, k, n);
        let o =
            crate::host::parallel::on_pool(|| fresh_vec(m * n, |o| times_w(o, &x, &w, m, k, n)));
        o.iter()
            .zip(&want)
            .for_each(|(p, q)| assert!((p - q).abs() < 1e-9));
        let mut acc = vec![1.0; m * n];
        crate::host::parallel::on_pool(|| times_w(Out::Add(&mut acc), &x, &w, m, k, n));
        acc.iter()
            .zip(&want)
            .for_each(|(p, q)| assert!((p - 1.0 - q).abs() < 1e-9));
    }

    #[test]
    fn products_match_naive() {
        let (m, a, b) = (7, 5, 3);
        let x: Vec<f64> = (0..m * a).map(|i| (i as f64 * 0.37).sin()).collect();
        let y: Vec<f64> = (0..m * b).map(|i| (i as f64 * 0.11).cos()).collect();
        let w: Vec<f64> = (0..a * b).map(|i| (i as f64 * 0.7).sin()).collect();
        let o = fresh_vec(m * b, |o| times_w(o, &x, &w, m, a, b));
        let want = naive(&x, &w, m, a, b);
        o.iter()
            .zip(&want)
            .for_each(|(p, q)| assert!((p - q).abs() < 1e-12));
        let o = fresh_vec(m * a, |o| times_wt(o, &y, &w, m, a, b));
        let want = naive(&y, &transpose(&w, a, b), m, b, a);
        o.iter()
            .zip(&want)
            .for_each(|(p, q)| assert!((p - q).abs() < 1e-12));
        let mut o = vec![2.0; a * b];
        at_b(Out::Add(&mut o), &x, &y, m, a, b);
        let want = naive(&transpose(&x, m, a), &y, a, m, b);
        o.iter()
            .zip(&want)
            .for_each(|(p, q)| assert!((p - 2.0 - q).abs() < 1e-12));
    }
}
