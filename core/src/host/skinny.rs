//! Products of a tall weight-transform matrix `W [P, c]` (P up to about 10^4 rows, c the
//! latent size) with a handful of rows (one per task). They are memory-bound: `gemm` packs W
//! into a buffer before multiplying (a second pass over it) and runs its microkernels on
//! tiles that are mostly empty at 1-5 rows. The kernels here make one pass over W with
//! register-blocked AVX2 loops (f32 on x86-64 CPUs with AVX2 and FMA, checked at run time),
//! in two halves of the rows of W that the two cores share when one is free
//! ([`super::parallel`]); every other case goes to `gemm` ([`super::kernels`]).

use std::any::TypeId;

use super::kernels::{self, Out, Real};

/// `out [t, P] (+)= z [t, c] @ W^T` for `W [P, c]`: `out[j, q] = z_j . W_q`.
pub fn rows_times_wt<R: Real>(out: Out<'_, R>, z: &[R], w: &[R], t: usize, p: usize, c: usize) {
    let sizes = [(z.len(), t * c), (w.len(), p * c), (out.len(), t * p)];
    check("rows_times_wt", sizes);
    #[cfg(target_arch = "x86_64")]
    let Some(out) = by_rows_on_avx2(out, p, t * p * c > 0, |dst, add, rows| {
        // SAFETY: the CPU has AVX2 and FMA; `check` bounded every index the kernel reads and
        // writes; R is f32 (by_rows_on_avx2), so the casts reinterpret f32 data as f32; the
        // parts write disjoint rows of the result.
        unsafe { avx2::rows_times_wt(dst.get(), add, as_f32(z), as_f32(w), t, p, c, rows) }
    }) else {
        return;
    };
    kernels::times_wt(out, z, w, t, p, c);
}

/// `out [t, c] (+)= g [t, P] @ W` for `W [P, c]`: `out_j = sum_q g[j, q] W_q`.
pub fn rows_times_w<R: Real>(out: Out<'_, R>, g: &[R], w: &[R], t: usize, p: usize, c: usize) {
    check(
        "rows_times_w",
        [(g.len(), t * p), (w.len(), p * c), (out.len(), t * c)],
    );
    #[cfg(target_arch = "x86_64")]
    if TypeId::of::<R>() == TypeId::of::<f32>() && kernels::has_avx2_fma() && t * p * c > 0 {
        let (gf, wf) = (as_f32(g), as_f32(w));
        let stride = c.div_ceil(8) * 8;
        let part = |rows: (usize, usize)| {
            let mut acc = vec![0.0f32; t * stride];
            // SAFETY: as in rows_times_wt; acc holds t * stride values.
            unsafe { avx2::rows_times_w(&mut acc, gf, wf, t, p, c, rows) };
            acc
        };
        // The parts' partial sums, added in order.
        let sums = collect_parts(p, part);
        let mut out = out;
        out.put(|i| {
            let at = (i / c) * stride + i % c;
            R::from_f64(sums.iter().map(|a| a[at]).sum::<f32>() as f64)
        });
        return;
    }
    kernels::times_w(out, g, w, t, p, c);
}

/// `y += x @ W` for one row `x [p]` and `W [p, c]` (a layer of an actor), with the row held
/// in registers while W streams past; `y` holds c values rounded up to a multiple of 8 (the
/// kernel stores whole vectors; the values past c are not meaningful). On the AVX2 kernel,
/// or in wasm with SIMD on [`super::simd4::row_times_w`]. Returns false, having written
/// nothing, where neither runs (then a plain loop does it).
pub fn row_times_w_padded(y: &mut [f32], x: &[f32], w: &[f32], c: usize) -> bool {
    let p = x.len();
    check(
        "row_times_w_padded",
        [(x.len(), p), (w.len(), p * c), (y.len(), c.div_ceil(8) * 8)],
    );
    #[cfg(target_arch = "x86_64")]
    if kernels::has_avx2_fma() && p * c > 0 {
        // SAFETY: the CPU has AVX2 and FMA; `check` bounded every index the kernel reads
        // (p rows of W, p values of x) and writes (c rounded up to 8 values of y); y is a
        // unique borrow, so it overlaps neither operand.
        unsafe { avx2::axpy_task(y.as_mut_ptr(), x.as_ptr(), w.as_ptr(), 0, p, c) };
        return true;
    }
    if super::simd4::IN_USE {
        super::simd4::row_times_w(y, x, w, c);
        return true;
    }
    false
}

/// Whether [`rows_times_wt`] (f32) gives every row of its result the same value whichever
/// rows of W it is given with: so on its AVX2 kernel, which computes each row on its own.
pub fn rows_are_exact_blockwise() -> bool {
    #[cfg(target_arch = "x86_64")]
    return kernels::has_avx2_fma();
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// Rows `rows.0..rows.1` of `lhs^T @ rhs [P, c]` for `lhs [k, P]`, `rhs [k, c]` (the sum of
/// k outer products: the gradient of W from k rows) into `out` (`(rows.1 - rows.0) x c`
/// values); each row has the same value whichever range it is computed in.
pub fn outer_sum_rows<R: Real>(
    out: Out<'_, R>,
    lhs: &[R],
    rhs: &[R],
    k: usize,
    p: usize,
    c: usize,
    rows: (usize, usize),
) {
    assert!(
        rows.0 <= rows.1 && rows.1 <= p,
        "outer_sum_rows: rows {rows:?} of {p}"
    );
    let n = rows.1 - rows.0;
    let sizes = [(lhs.len(), k * p), (rhs.len(), k * c), (out.len(), n * c)];
    check("outer_sum_rows", sizes);
    #[cfg(target_arch = "x86_64")]
    let Some(out) = by_rows_on_avx2(out, n, k * n * c > 0, |dst, add, part| {
        let part = (rows.0 + part.0, rows.0 + part.1);
        // SAFETY: as in rows_times_wt; the kernel writes row q at row q - rows.0 of out.
        unsafe {
            avx2::outer_sum(
                dst.get(),
                add,
                as_f32(lhs),
                as_f32(rhs),
                k,
                p,
                c,
                part,
                rows.0,
            )
        }
    }) else {
        return;
    };
    kernels::at_b_rows(out, lhs, rhs, k, p, c, rows);
}

/// Rows of W from which a product is done in two parts (see [`super::parallel`]).
#[cfg(target_arch = "x86_64")]
const SPLIT_ROWS: usize = 2048;

/// Runs `f` on the row ranges of a product: all rows, or two halves (in parallel where a
/// core is free).
#[cfg(target_arch = "x86_64")]
fn on_parts(p: usize, f: impl Fn((usize, usize)) + Sync) {
    collect_parts(p, f);
}

/// `f` of every row range (see [`on_parts`]), in order. The ranges depend on `p` alone.
#[cfg(target_arch = "x86_64")]
fn collect_parts<T: Send>(p: usize, f: impl Fn((usize, usize)) -> T + Sync) -> Vec<T> {
    if p >= SPLIT_ROWS {
        let mid = p / 2 / 8 * 8;
        let (a, b) = super::parallel::join(|| f((0, mid)), || f((mid, p)));
        vec![a, b]
    } else {
        vec![f((0, p))]
    }
}

/// A destination pointer shared by the threads that write disjoint parts of it.
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy)]
struct SendPtr(*mut f32);
// SAFETY: the parts a pointer is shared between write disjoint entries.
#[cfg(target_arch = "x86_64")]
unsafe impl Send for SendPtr {}
// SAFETY: as above.
#[cfg(target_arch = "x86_64")]
unsafe impl Sync for SendPtr {}
#[cfg(target_arch = "x86_64")]
impl SendPtr {
    fn get(self) -> *mut f32 {
        self.0
    }
}

/// Asserts that each `(have, need)` pair of sizes (operands, then destination) has enough.
fn check(what: &str, sizes: [(usize, usize); 3]) {
    assert!(
        sizes.iter().all(|&(have, need)| have >= need),
        "{what}: sizes (have, need) of the operands and the destination: {sizes:?}"
    );
}

/// Runs an AVX2 kernel that writes rows `rows.0..rows.1` (of W's side) of the destination, on
/// the row parts of the product, when R is f32, the CPU has AVX2 and FMA, and `nonempty`;
/// otherwise hands the destination back for `gemm`.
#[cfg(target_arch = "x86_64")]
fn by_rows_on_avx2<'o, R: Real>(
    mut out: Out<'o, R>,
    p: usize,
    nonempty: bool,
    kernel: impl Fn(SendPtr, bool, (usize, usize)) + Sync,
) -> Option<Out<'o, R>> {
    if nonempty && kernels::has_avx2_fma() {
        if let Some((dst, add)) = f32_out(&mut out) {
            let dst = SendPtr(dst);
            on_parts(p, |rows| kernel(dst, add, rows));
            return None;
        }
    }
    Some(out)
}

/// The destination as f32 storage and whether it is added to, when R is f32.
#[cfg(target_arch = "x86_64")]
fn f32_out<R: Real>(out: &mut Out<'_, R>) -> Option<(*mut f32, bool)> {
    if TypeId::of::<R>() != TypeId::of::<f32>() {
        return None;
    }
    Some(match out {
        Out::Fresh(s) => (s.as_mut_ptr().cast(), false),
        Out::Add(s) => (s.as_mut_ptr().cast(), true),
    })
}

/// A slice of R as f32 (only called when R is f32).
pub(super) fn as_f32<R: Real>(x: &[R]) -> &[f32] {
    assert_eq!(TypeId::of::<R>(), TypeId::of::<f32>());
    // SAFETY: R is f32 (asserted), so the layout is the same.
    unsafe { std::slice::from_raw_parts(x.as_ptr().cast(), x.len()) }
}

/// A mutable slice of R as f32 (only called when R is f32).
pub(super) fn as_f32_mut<R: Real>(x: &mut [R]) -> &mut [f32] {
    assert_eq!(TypeId::of::<R>(), TypeId::of::<f32>());
    // SAFETY: R is f32 (asserted), so the layout is the same.
    unsafe { std::slice::from_raw_parts_mut(x.as_mut_ptr().cast(), x.len()) }
}

// The register blocks are arrays indexed by constant loop bounds, which the compiler unrolls
// into registers; iterators over them would hide that.
#[cfg(target_arch = "x86_64")]
#[allow(clippy::needless_range_loop)]
pub(super) mod avx2 {
    use std::arch::x86_64::*;

    /// Lanes `0..n` set (n in 1..=8).
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn mask(n: usize) -> __m256i {
        let idx = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        _mm256_cmpgt_epi32(_mm256_set1_epi32(n as i32), idx)
    }

    /// The sum of the eight lanes of `v`.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    pub(crate) unsafe fn hsum(v: __m256) -> f32 {
        let s = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
        let s = _mm_add_ps(s, _mm_movehl_ps(s, s));
        let s = _mm_add_ss(s, _mm_shuffle_ps(s, s, 1));
        _mm_cvtss_f32(s)
    }

    #[inline]
    unsafe fn put(dst: *mut f32, add: bool, v: f32) {
        if add {
            *dst += v;
        } else {
            dst.write(v);
        }
    }

    /// Dot products of rows `q..q + RB` of W with rows `j..j + JB` of z.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn dot_block<const RB: usize, const JB: usize>(
        out: *mut f32,
        add: bool,
        z: *const f32,
        w: *const f32,
        q: usize,
        j: usize,
        p: usize,
        c: usize,
    ) {
        let mut acc = [[_mm256_setzero_ps(); JB]; RB];
        let full = c / 8;
        let rem = c % 8;
        for i in 0..full {
            let mut wv = [_mm256_setzero_ps(); RB];
            for r in 0..RB {
                wv[r] = _mm256_loadu_ps(w.add((q + r) * c + i * 8));
            }
            for jj in 0..JB {
                let zv = _mm256_loadu_ps(z.add((j + jj) * c + i * 8));
                for r in 0..RB {
                    acc[r][jj] = _mm256_fmadd_ps(wv[r], zv, acc[r][jj]);
                }
            }
        }
        if rem > 0 {
            let m = mask(rem);
            let mut wv = [_mm256_setzero_ps(); RB];
            for r in 0..RB {
                wv[r] = _mm256_maskload_ps(w.add((q + r) * c + full * 8), m);
            }
            for jj in 0..JB {
                let zv = _mm256_maskload_ps(z.add((j + jj) * c + full * 8), m);
                for r in 0..RB {
                    acc[r][jj] = _mm256_fmadd_ps(wv[r], zv, acc[r][jj]);
                }
            }
        }
        for r in 0..RB {
            for jj in 0..JB {
                put(out.add((j + jj) * p + q + r), add, hsum(acc[r][jj]));
            }
        }
    }

    /// Tasks `j..j + JB` against every row of W, two rows at a time.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn dot_tasks<const JB: usize>(
        out: *mut f32,
        add: bool,
        z: *const f32,
        w: *const f32,
        j: usize,
        p: usize,
        c: usize,
        rows: (usize, usize),
    ) {
        let mut q = rows.0;
        while q + 2 <= rows.1 {
            dot_block::<2, JB>(out, add, z, w, q, j, p, c);
            q += 2;
        }
        if q < rows.1 {
            dot_block::<1, JB>(out, add, z, w, q, j, p, c);
        }
    }

    /// See [`super::rows_times_wt`], for the rows `rows.0..rows.1` of W; `out` holds `t * p`
    /// values (uninitialised unless `add`).
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    pub unsafe fn rows_times_wt(
        out: *mut f32,
        add: bool,
        z: &[f32],
        w: &[f32],
        t: usize,
        p: usize,
        c: usize,
        rows: (usize, usize),
    ) {
        let (z, w) = (z.as_ptr(), w.as_ptr());
        let mut j = 0;
        while j < t {
            let jb = (t - j).min(5);
            match jb {
                5 => dot_tasks::<5>(out, add, z, w, j, p, c, rows),
                4 => dot_tasks::<4>(out, add, z, w, j, p, c, rows),
                3 => dot_tasks::<3>(out, add, z, w, j, p, c, rows),
                2 => dot_tasks::<2>(out, add, z, w, j, p, c, rows),
                _ => dot_tasks::<1>(out, add, z, w, j, p, c, rows),
            }
            j += jb;
        }
    }

    /// `acc` (vectors `v0..v0 + NV` of one task's row, then with `MASKED` the partial vector
    /// of `m` lanes after them) += sum over rows `q0..q1` of `g[q] W_q`. Each row is read
    /// front to back, so W streams from memory in order.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn axpy_block<const NV: usize, const MASKED: bool>(
        acc: *mut f32,
        g: *const f32,
        w: *const f32,
        q0: usize,
        q1: usize,
        c: usize,
        v0: usize,
        m: __m256i,
    ) {
        let mut a = [_mm256_setzero_ps(); NV];
        for v in 0..NV {
            a[v] = _mm256_loadu_ps(acc.add((v0 + v) * 8));
        }
        let mut am = _mm256_setzero_ps();
        if MASKED {
            am = _mm256_loadu_ps(acc.add((v0 + NV) * 8));
        }
        for q in q0..q1 {
            let row = w.add(q * c + v0 * 8);
            let s = _mm256_broadcast_ss(&*g.add(q));
            for v in 0..NV {
                a[v] = _mm256_fmadd_ps(s, _mm256_loadu_ps(row.add(v * 8)), a[v]);
            }
            if MASKED {
                am = _mm256_fmadd_ps(s, _mm256_maskload_ps(row.add(NV * 8), m), am);
            }
        }
        for v in 0..NV {
            _mm256_storeu_ps(acc.add((v0 + v) * 8), a[v]);
        }
        if MASKED {
            _mm256_storeu_ps(acc.add((v0 + NV) * 8), am);
        }
    }

    /// One task's `g @ W` over rows `q0..q1` into `acc` (its row, `stride` values), every
    /// column group: up to 12 full vectors at a time, the partial one with the last group.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    pub unsafe fn axpy_task(
        acc: *mut f32,
        g: *const f32,
        w: *const f32,
        q0: usize,
        q1: usize,
        c: usize,
    ) {
        let (full, rem) = (c / 8, c % 8);
        let m = mask(rem.max(1));
        let masked = rem > 0;
        let mut v0 = 0;
        while full - v0 >= 12 {
            if full - v0 == 12 && masked {
                return axpy_block::<12, true>(acc, g, w, q0, q1, c, v0, m);
            }
            axpy_block::<12, false>(acc, g, w, q0, q1, c, v0, m);
            v0 += 12;
        }
        while full - v0 >= 4 {
            axpy_block::<4, false>(acc, g, w, q0, q1, c, v0, m);
            v0 += 4;
        }
        while full - v0 >= 1 {
            if full - v0 == 1 && masked {
                return axpy_block::<1, true>(acc, g, w, q0, q1, c, v0, m);
            }
            axpy_block::<1, false>(acc, g, w, q0, q1, c, v0, m);
            v0 += 1;
        }
        if masked {
            axpy_block::<0, true>(acc, g, w, q0, q1, c, v0, m);
        }
    }

    /// `acc [t, stride]` += `g @ W` over the rows `rows.0..rows.1` of W (see
    /// [`super::rows_times_w`]); `stride` is c rounded up to 8.
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    pub unsafe fn rows_times_w(
        acc: &mut [f32],
        g: &[f32],
        w: &[f32],
        t: usize,
        p: usize,
        c: usize,
        rows: (usize, usize),
    ) {
        let stride = c.div_ceil(8) * 8;
        assert!(acc.len() >= t * stride);
        let (g, w, a) = (g.as_ptr(), w.as_ptr(), acc.as_mut_ptr());
        // Blocks of rows of W stay in the first-level cache while every task reads them:
        // one pass over W from memory.
        const ROWS: usize = 48;
        let mut q0 = rows.0;
        while q0 < rows.1 {
            let q1 = (q0 + ROWS).min(rows.1);
            for j in 0..t {
                axpy_task(a.add(j * stride), g.add(j * p), w, q0, q1, c);
            }
            q0 = q1;
        }
    }

    /// Rows `q..q + RB` of `lhs^T rhs` for column vectors `v0..v0 + NV` into the rows of
    /// `out` from its start (rhs padded to `stride` columns; the vector past column c is
    /// stored partially).
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn outer_block<const RB: usize, const NV: usize>(
        out: *mut f32,
        add: bool,
        lhs: *const f32,
        rhs: *const f32,
        stride: usize,
        k: usize,
        q: usize,
        p: usize,
        c: usize,
        v0: usize,
    ) {
        let mut a = [[_mm256_setzero_ps(); NV]; RB];
        for i in 0..k {
            let row = rhs.add(i * stride + v0 * 8);
            let mut x = [_mm256_setzero_ps(); NV];
            for v in 0..NV {
                x[v] = _mm256_loadu_ps(row.add(v * 8));
            }
            for r in 0..RB {
                let s = _mm256_broadcast_ss(&*lhs.add(i * p + q + r));
                for v in 0..NV {
                    a[r][v] = _mm256_fmadd_ps(s, x[v], a[r][v]);
                }
            }
        }
        for r in 0..RB {
            for v in 0..NV {
                let col = (v0 + v) * 8;
                let dst = out.add(r * c + col);
                let n = (c - col).min(8);
                if n == 8 {
                    let val = if add {
                        _mm256_add_ps(_mm256_loadu_ps(dst), a[r][v])
                    } else {
                        a[r][v]
                    };
                    _mm256_storeu_ps(dst, val);
                } else {
                    let m = mask(n);
                    let val = if add {
                        _mm256_add_ps(_mm256_maskload_ps(dst, m), a[r][v])
                    } else {
                        a[r][v]
                    };
                    _mm256_maskstore_ps(dst, m, val);
                }
            }
        }
    }

    /// Rows `q..q + RB` of the outer-product sum, every column group.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn outer_rows<const RB: usize>(
        out: *mut f32,
        add: bool,
        lhs: *const f32,
        rhs: *const f32,
        stride: usize,
        k: usize,
        q: usize,
        p: usize,
        c: usize,
        row0: usize,
    ) {
        let out = out.add((q - row0) * c);
        let nvec = stride / 8;
        let mut v0 = 0;
        while v0 + 4 <= nvec {
            outer_block::<RB, 4>(out, add, lhs, rhs, stride, k, q, p, c, v0);
            v0 += 4;
        }
        while v0 < nvec {
            outer_block::<RB, 1>(out, add, lhs, rhs, stride, k, q, p, c, v0);
            v0 += 1;
        }
    }

    /// See [`super::outer_sum_rows`], for the rows `rows.0..rows.1` of the result, row q written
    /// at row `q - row0` of `out` (uninitialised unless `add`).
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    pub unsafe fn outer_sum(
        out: *mut f32,
        add: bool,
        lhs: &[f32],
        rhs: &[f32],
        k: usize,
        p: usize,
        c: usize,
        rows: (usize, usize),
        row0: usize,
    ) {
        let stride = c.div_ceil(8) * 8;
        let mut padded = vec![0.0f32; k * stride];
        for (dst, src) in padded.chunks_exact_mut(stride).zip(rhs.chunks_exact(c)) {
            dst[..c].copy_from_slice(src);
        }
        let (l, r) = (lhs.as_ptr(), padded.as_ptr());
        let mut q = rows.0;
        while q + 2 <= rows.1 {
            outer_rows::<2>(out, add, l, r, stride, k, q, p, c, row0);
            q += 2;
        }
        if q < rows.1 {
            outer_rows::<1>(out, add, l, r, stride, k, q, p, c, row0);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::host::kernels::fresh_vec;

    fn data(n: usize, seed: f32) -> Vec<f32> {
        (0..n).map(|i| (i as f32 * seed).sin()).collect()
    }

    fn close(a: &[f32], b: &[f32]) {
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() < 1e-4 * (1.0 + y.abs()), "{x} vs {y}");
        }
    }

    /// `kernel` writing fresh storage gives `want`; adding to storage of `base` gives
    /// `want + base`.
    fn fresh_and_added(want: &[f32], base: f32, kernel: impl Fn(Out<'_, f32>)) {
        close(&fresh_vec(want.len(), &kernel), want);
        let mut acc = vec![base; want.len()];
        kernel(Out::Add(&mut acc));
        close(&acc, &want.iter().map(|v| v + base).collect::<Vec<_>>());
    }

    /// The kernels against `gemm` (the reference products), fresh and accumulating, at sizes
    /// that exercise every block shape and partial vector.
    #[test]
    fn skinny_products_match_gemm_at_awkward_sizes() {
        let sizes = [
            (1, 1, 1),
            (5, 10100, 100),
            (3, 7, 13),
            (6, 9, 16),
            (2, 5, 7),
            (7, 33, 21),
            (11, 50, 40),
            (16, 101, 9),
        ];
        for (t, p, c) in sizes {
            let z = data(t * c, 0.37);
            let g = data(t * p, 0.91);
            let w = data(p * c, 0.13);
            let want = fresh_vec(t * p, |o| kernels::times_wt(o, &z, &w, t, p, c));
            fresh_and_added(&want, 1.0, |o| rows_times_wt(o, &z, &w, t, p, c));
            let want = fresh_vec(t * c, |o| kernels::times_w(o, &g, &w, t, p, c));
            fresh_and_added(&want, 2.0, |o| rows_times_w(o, &g, &w, t, p, c));
            let want = fresh_vec(p * c, |o| kernels::at_b(o, &g, &z, t, p, c));
            fresh_and_added(&want, -1.0, |o| outer_sum_rows(o, &g, &z, t, p, c, (0, p)));
            // A range of rows has the values of those rows of the whole product.
            let whole = fresh_vec(p * c, |o| outer_sum_rows(o, &g, &z, t, p, c, (0, p)));
            let rows = (p / 3, p - p / 4);
            let part = fresh_vec((rows.1 - rows.0) * c, |o| {
                outer_sum_rows(o, &g, &z, t, p, c, rows)
            });
            assert_eq!(part, whole[rows.0 * c..rows.1 * c]);
        }
    }
}
