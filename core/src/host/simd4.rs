//! Kernels on vectors of four f32 lanes, for the browser: on wasm32 built with `simd128`
//! ([`IN_USE`]) they run on wasm SIMD (`core::arch::wasm32`) and take the place of the `gemm`
//! crate's products and of the AVX2 kernels of [`super::skinny`] and
//! [`super::column_blocks`]. Elsewhere [`V4`] is a plain array of four values, so the same
//! kernels, with the same operations in the same order, run (slowly) in the native tests.
//!
//! wasm SIMD has no fused multiply-add: every `a * b + c` here is a multiplication and an
//! addition, each rounded, so results differ from the FMA kernels of native x86-64 in the
//! last bits. Each kernel sums in a fixed order that depends on the sizes alone.

use super::kernels::Out;

/// Whether the kernels of this module do the products: on wasm32 built with the `simd128`
/// target feature (`web/.cargo/config.toml`). Without it they would run on the array
/// emulation of [`V4`], slower than the `gemm` crate, so they are left out there.
pub const IN_USE: bool = cfg!(all(target_arch = "wasm32", target_feature = "simd128"));

#[cfg(all(target_arch = "wasm32", target_feature = "simd128"))]
mod lanes {
    use core::arch::wasm32::*;

    /// Four f32 lanes: a wasm `v128`.
    #[derive(Clone, Copy, Debug)]
    pub struct V4(v128);

    impl V4 {
        /// All lanes 0.
        #[inline(always)]
        pub fn zero() -> Self {
            Self(f32x4_splat(0.0))
        }

        /// All lanes `x`.
        #[inline(always)]
        pub fn splat(x: f32) -> Self {
            Self(f32x4_splat(x))
        }

        /// Lanes `p[0..4]`.
        ///
        /// # Safety
        /// `p..p + 4` must be readable (no alignment needed).
        #[inline(always)]
        pub unsafe fn load(p: *const f32) -> Self {
            Self(v128_load(p.cast()))
        }

        /// Writes the lanes to `p[0..4]`.
        ///
        /// # Safety
        /// `p..p + 4` must be writable (no alignment needed).
        #[inline(always)]
        pub unsafe fn store(self, p: *mut f32) {
            v128_store(p.cast(), self.0)
        }

        /// The sum of the lanes, as `(l0 + l2) + (l1 + l3)`.
        #[inline(always)]
        pub fn sum(self) -> f32 {
            let s = f32x4_add(self.0, i32x4_shuffle::<2, 3, 0, 1>(self.0, self.0));
            f32x4_extract_lane::<0>(s) + f32x4_extract_lane::<1>(s)
        }
    }

    /// Lane by lane `self + o`.
    impl std::ops::Add for V4 {
        type Output = Self;
        #[inline(always)]
        fn add(self, o: Self) -> Self {
            Self(f32x4_add(self.0, o.0))
        }
    }

    /// Lane by lane `self * o`.
    impl std::ops::Mul for V4 {
        type Output = Self;
        #[inline(always)]
        fn mul(self, o: Self) -> Self {
            Self(f32x4_mul(self.0, o.0))
        }
    }
}

#[cfg(not(all(target_arch = "wasm32", target_feature = "simd128")))]
mod lanes {
    /// Four f32 lanes: an array where wasm SIMD is not there (the same operations, lane by
    /// lane, so the same results).
    #[derive(Clone, Copy, Debug)]
    pub struct V4([f32; 4]);

    impl V4 {
        /// All lanes 0.
        #[inline(always)]
        pub fn zero() -> Self {
            Self([0.0; 4])
        }

        /// All lanes `x`.
        #[inline(always)]
        pub fn splat(x: f32) -> Self {
            Self([x; 4])
        }

        /// Lanes `p[0..4]`.
        ///
        /// # Safety
        /// `p..p + 4` must be readable (no alignment needed).
        #[inline(always)]
        pub unsafe fn load(p: *const f32) -> Self {
            Self(p.cast::<[f32; 4]>().read_unaligned())
        }

        /// Writes the lanes to `p[0..4]`.
        ///
        /// # Safety
        /// `p..p + 4` must be writable (no alignment needed).
        #[inline(always)]
        pub unsafe fn store(self, p: *mut f32) {
            p.cast::<[f32; 4]>().write_unaligned(self.0)
        }

        /// The sum of the lanes, as `(l0 + l2) + (l1 + l3)`.
        #[inline(always)]
        pub fn sum(self) -> f32 {
            let [a, b, c, d] = self.0;
            (a + c) + (b + d)
        }
    }

    /// Lane by lane `self + o`.
    impl std::ops::Add for V4 {
        type Output = Self;
        #[inline(always)]
        fn add(self, o: Self) -> Self {
            Self(std::array::from_fn(|i| self.0[i] + o.0[i]))
        }
    }

    /// Lane by lane `self * o`.
    impl std::ops::Mul for V4 {
        type Output = Self;
        #[inline(always)]
        fn mul(self, o: Self) -> Self {
            Self(std::array::from_fn(|i| self.0[i] * o.0[i]))
        }
    }
}

pub use lanes::V4;

impl V4 {
    /// `self + a * b`, lane by lane (a multiplication and an addition, each rounded).
    #[inline(always)]
    pub fn mul_add(self, a: Self, b: Self) -> Self {
        self + a * b
    }

    /// Lanes `p[0..n]`, the others 0 (`n` at most 4).
    ///
    /// # Safety
    /// `p..p + n` must be readable.
    #[inline(always)]
    pub unsafe fn load_first(p: *const f32, n: usize) -> Self {
        let mut v = [0.0f32; 4];
        for (i, x) in v.iter_mut().enumerate().take(n) {
            *x = *p.add(i);
        }
        Self::load(v.as_ptr())
    }

    /// Writes lanes `0..n` to `p[0..n]` (`n` at most 4).
    ///
    /// # Safety
    /// `p..p + n` must be writable.
    #[inline(always)]
    pub unsafe fn store_first(self, p: *mut f32, n: usize) {
        let mut v = [0.0f32; 4];
        self.store(v.as_mut_ptr());
        for (i, &x) in v.iter().enumerate().take(n) {
            p.add(i).write(x);
        }
    }
}

/// Rows of the destination per register block of [`gemm`].
const MR: usize = 4;
/// Columns per panel of [`gemm`] (two vectors).
const NR: usize = 8;

/// `dst [m, n] (+)= lhs [m, k] @ rhs [k, n]` with explicit (row, column) strides of lhs and
/// rhs; dst is row-major. Register blocks of 4 rows x 8 columns (8 vector accumulators: a
/// browser's engine has 16 vector registers on x86-64) go over k in order; where rhs has
/// column stride 1 its rows are read in place, otherwise rhs is first copied into panels of
/// 8 columns. Every entry is `sum_l lhs[i, l] rhs[l, j]` summed over l in order, then added
/// to dst (when adding).
#[allow(clippy::too_many_arguments)]
pub fn gemm(
    mut dst: Out<'_, f32>,
    m: usize,
    n: usize,
    k: usize,
    lhs: &[f32],
    (lrs, lcs): (usize, usize),
    rhs: &[f32],
    (rrs, rcs): (usize, usize),
) {
    assert!(dst.len() >= m * n, "simd4::gemm destination too small");
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        dst.slice(0, m * n).put(|_| 0.0);
        return;
    }
    let last = |rs: usize, cs: usize, rows: usize, cols: usize| (rows - 1) * rs + (cols - 1) * cs;
    assert!(
        lhs.len() > last(lrs, lcs, m, k),
        "simd4::gemm lhs too small"
    );
    assert!(
        rhs.len() > last(rrs, rcs, k, n),
        "simd4::gemm rhs too small"
    );
    let (full, tail) = (n / NR, n % NR);
    let tail_width = if tail <= 4 { 4 } else { NR };
    // Where rhs has column stride 1 its rows are read in place (every column but the tail's);
    // otherwise the full panels are copied too: panel p holds rows l of columns p * 8.. at
    // `p * k * 8 + l * 8`, then the tail's panel `tail_width` wide (zero-padded).
    let packed_cols = if rcs == 1 { 0 } else { full * NR };
    let mut packed = vec![0.0f32; packed_cols * k + if tail > 0 { k * tail_width } else { 0 }];
    let (main, tail_pack) = packed.split_at_mut(packed_cols * k);
    for j in 0..packed_cols {
        let (panel, c) = (j / NR, j % NR);
        let dst = &mut main[panel * k * NR..(panel + 1) * k * NR];
        for (l, x) in dst.chunks_exact_mut(NR).enumerate() {
            x[c] = rhs[l * rrs + j * rcs];
        }
    }
    for c in 0..tail {
        let j = full * NR + c;
        for (l, x) in tail_pack.chunks_exact_mut(tail_width).enumerate() {
            x[c] = rhs[l * rrs + j * rcs];
        }
    }
    let (main, tail_pack) = (&*main, &*tail_pack);
    let (ptr, add) = match &mut dst {
        Out::Fresh(s) => (s.as_mut_ptr().cast::<f32>(), false),
        Out::Add(s) => (s.as_mut_ptr(), true),
    };
    let d = Dst { ptr, add, n };
    let a = Lhs {
        ptr: lhs.as_ptr(),
        rs: lrs,
        cs: lcs,
        k,
    };
    let panel = |p: usize| -> (*const f32, usize) {
        if rcs == 1 {
            (rhs[p * NR..].as_ptr(), rrs)
        } else {
            (main[p * k * NR..].as_ptr(), NR)
        }
    };
    let mut i = 0;
    while i < m {
        let rows = (m - i).min(MR);
        for p in 0..full {
            let (b, bs) = panel(p);
            // SAFETY: the asserts above bound every lhs and rhs index the block reads (rows
            // i..i + rows, columns p * 8..p * 8 + 8 < n); dst holds m x n values and the block
            // writes rows i..i + rows, columns p * 8.. p * 8 + 8; the packed panels hold k x 8.
            unsafe { block_rows(rows, d, a, i, p * NR, NR, b, bs, false) };
        }
        if tail > 0 {
            // SAFETY: as above; the tail's panel holds k x tail_width values.
            unsafe {
                block_rows(
                    rows,
                    d,
                    a,
                    i,
                    full * NR,
                    tail,
                    tail_pack.as_ptr(),
                    tail_width,
                    tail_width == 4,
                )
            };
        }
        i += rows;
    }
}

/// Where [`gemm`] writes: row-major, `n` per row, overwritten or added to.
#[derive(Clone, Copy)]
struct Dst {
    ptr: *mut f32,
    add: bool,
    n: usize,
}

/// The left operand of [`gemm`]: strides and the inner size `k`.
#[derive(Clone, Copy)]
struct Lhs {
    ptr: *const f32,
    rs: usize,
    cs: usize,
    k: usize,
}

/// [`block`] for `rows` (1 to 4) rows and one or two vectors of columns.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
unsafe fn block_rows(
    rows: usize,
    d: Dst,
    a: Lhs,
    i: usize,
    j: usize,
    cols: usize,
    b: *const f32,
    bs: usize,
    one_vector: bool,
) {
    match (rows, one_vector) {
        (4, false) => block::<4, 2>(d, a, i, j, cols, b, bs),
        (3, false) => block::<3, 2>(d, a, i, j, cols, b, bs),
        (2, false) => block::<2, 2>(d, a, i, j, cols, b, bs),
        (_, false) => block::<1, 2>(d, a, i, j, cols, b, bs),
        (4, true) => block::<4, 1>(d, a, i, j, cols, b, bs),
        (3, true) => block::<3, 1>(d, a, i, j, cols, b, bs),
        (2, true) => block::<2, 1>(d, a, i, j, cols, b, bs),
        (_, true) => block::<1, 1>(d, a, i, j, cols, b, bs),
    }
}

/// Rows `i..i + R` and columns `j..j + cols` (at most `4 NV`) of the product: the rhs
/// panel's row l is `b[l * bs..l * bs + 4 NV]`.
// The register block is an array indexed by constant loop bounds, which the compiler unrolls
// into registers; iterators over it would hide that.
#[allow(clippy::needless_range_loop)]
#[inline(never)]
unsafe fn block<const R: usize, const NV: usize>(
    d: Dst,
    a: Lhs,
    i: usize,
    j: usize,
    cols: usize,
    b: *const f32,
    bs: usize,
) {
    let mut acc = [[V4::zero(); NV]; R];
    let mut rows = [a.ptr; R];
    for r in 0..R {
        rows[r] = a.ptr.add((i + r) * a.rs);
    }
    for l in 0..a.k {
        let mut bv = [V4::zero(); NV];
        for v in 0..NV {
            bv[v] = V4::load(b.add(l * bs + 4 * v));
        }
        for r in 0..R {
            let x = V4::splat(*rows[r].add(l * a.cs));
            for v in 0..NV {
                acc[r][v] = acc[r][v].mul_add(x, bv[v]);
            }
        }
    }
    for r in 0..R {
        for v in 0..NV {
            let lanes = cols.saturating_sub(4 * v).min(4);
            if lanes == 0 {
                continue;
            }
            let out = d.ptr.add((i + r) * d.n + j + 4 * v);
            let mut val = acc[r][v];
            if lanes == 4 {
                if d.add {
                    val = V4::load(out) + val;
                }
                val.store(out);
            } else {
                if d.add {
                    val = V4::load_first(out, lanes) + val;
                }
                val.store_first(out, lanes);
            }
        }
    }
}

/// `y += x @ W` for one row `x [p]` and `W [p, c]` (a layer of an actor), skipping the rows
/// of W where x is 0 (after a ReLU, about half of them). `y` holds at least `c` rounded up to
/// a multiple of 4 values (the kernel stores whole vectors; the values past c are not
/// meaningful). Up to 8 vectors of y stay in registers while the rows of W stream past; each
/// entry sums `x_q W[q, j]` over the nonzero x_q in order, as a plain loop would.
pub fn row_times_w(y: &mut [f32], x: &[f32], w: &[f32], c: usize) {
    let p = x.len();
    assert!(
        w.len() >= p * c && y.len() >= c.div_ceil(4) * 4,
        "simd4::row_times_w: {} values of W for {p} x {c}, {} of y",
        w.len(),
        y.len()
    );
    // The nonzero entries of x, a chunk at a time on the stack (an actor must not allocate).
    const CHUNK: usize = 128;
    let mut nonzero = [(0usize, 0.0f32); CHUNK];
    for (chunk, xs) in x.chunks(CHUNK).enumerate() {
        let mut count = 0;
        for (i, &v) in xs.iter().enumerate() {
            if v != 0.0 {
                nonzero[count] = (chunk * CHUNK + i, v);
                count += 1;
            }
        }
        add_rows(y, &nonzero[..count], w, c);
    }
}

/// `y += sum over (q, x_q) in nonzero of x_q W_q`, the rows in order (see [`row_times_w`],
/// whose asserts bound every index).
fn add_rows(y: &mut [f32], nonzero: &[(usize, f32)], w: &[f32], c: usize) {
    let (full, rem) = (c / 4, c % 4);
    let mut v0 = 0;
    while v0 < full {
        let nv = (full - v0).min(8);
        // SAFETY: vectors v0..v0 + nv are whole vectors of every row of W (4 (v0 + nv) <= c)
        // and of y (asserted).
        unsafe {
            match nv {
                8 => axpy_vectors::<8>(y, nonzero, w, c, v0),
                7 => axpy_vectors::<7>(y, nonzero, w, c, v0),
                6 => axpy_vectors::<6>(y, nonzero, w, c, v0),
                5 => axpy_vectors::<5>(y, nonzero, w, c, v0),
                4 => axpy_vectors::<4>(y, nonzero, w, c, v0),
                3 => axpy_vectors::<3>(y, nonzero, w, c, v0),
                2 => axpy_vectors::<2>(y, nonzero, w, c, v0),
                _ => axpy_vectors::<1>(y, nonzero, w, c, v0),
            }
        }
        v0 += nv;
    }
    if rem > 0 {
        let at = full * 4;
        // SAFETY: y holds at + 4 values (asserted); row q of W has rem values from at on and,
        // but for the last row of W, the next row's first values after them, so a whole
        // vector is read there (its lanes past c land in y's padding).
        unsafe {
            let mut acc = V4::load(y.as_ptr().add(at));
            for &(q, xq) in nonzero {
                let row = w.as_ptr().add(q * c + at);
                let wq = if q + 1 < w.len() / c {
                    V4::load(row)
                } else {
                    V4::load_first(row, rem)
                };
                acc = acc.mul_add(V4::splat(xq), wq);
            }
            acc.store(y.as_mut_ptr().add(at));
        }
    }
}

/// Vectors `v0..v0 + NV` of `y += x @ W` over the nonzero entries of x.
#[allow(clippy::needless_range_loop)]
#[inline(never)]
unsafe fn axpy_vectors<const NV: usize>(
    y: &mut [f32],
    nonzero: &[(usize, f32)],
    w: &[f32],
    c: usize,
    v0: usize,
) {
    let y = y.as_mut_ptr().add(4 * v0);
    let w = w.as_ptr().add(4 * v0);
    let mut acc = [V4::zero(); NV];
    for v in 0..NV {
        acc[v] = V4::load(y.add(4 * v));
    }
    for &(q, xq) in nonzero {
        let s = V4::splat(xq);
        let row = w.add(q * c);
        for v in 0..NV {
            acc[v] = acc[v].mul_add(s, V4::load(row.add(4 * v)));
        }
    }
    for v in 0..NV {
        acc[v].store(y.add(4 * v));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::host::kernels::fresh_vec;

    fn data(n: usize, seed: f32) -> Vec<f32> {
        (0..n).map(|i| (i as f32 * seed).sin()).collect()
    }

    /// `lhs @ rhs` with the same order of operations as the kernel: each entry summed over l
    /// in order, one multiplication and one addition each.
    #[allow(clippy::too_many_arguments)]
    fn in_order(
        m: usize,
        n: usize,
        k: usize,
        lhs: &[f32],
        (lrs, lcs): (usize, usize),
        rhs: &[f32],
        (rrs, rcs): (usize, usize),
    ) -> Vec<f32> {
        let mut o = vec![0.0f32; m * n];
        for i in 0..m {
            for j in 0..n {
                let mut s = 0.0f32;
                for l in 0..k {
                    s += lhs[i * lrs + l * lcs] * rhs[l * rrs + j * rcs];
                }
                o[i * n + j] = s;
            }
        }
        o
    }

    /// Every shape of block, panel and tail, with rhs by rows (read in place) and by columns
    /// (packed) and lhs transposed: the kernel gives exactly the in-order sums, fresh and
    /// added to.
    #[test]
    fn gemm_gives_the_in_order_sums_exactly() {
        for (m, n, k) in [
            (1, 1, 1),
            (4, 8, 3),
            (7, 13, 5),
            (9, 100, 17),
            (5, 6, 2),
            (3, 21, 4),
        ] {
            let lhs = data(m * k, 0.37);
            let rhs = data(k * n, 0.11);
            for (ls, rs) in [((k, 1), (n, 1)), ((1, m), (1, k)), ((k, 1), (1, k))] {
                let want = in_order(m, n, k, &lhs, ls, &rhs, rs);
                let got = fresh_vec(m * n, |o| gemm(o, m, n, k, &lhs, ls, &rhs, rs));
                assert_eq!(got, want, "{m} x {n} x {k}, strides {ls:?} {rs:?}");
                let mut acc = vec![1.5f32; m * n];
                gemm(Out::Add(&mut acc), m, n, k, &lhs, ls, &rhs, rs);
                let added: Vec<f32> = want.iter().map(|v| 1.5 + v).collect();
                assert_eq!(acc, added, "adding: {m} x {n} x {k}");
            }
        }
        let mut none: Vec<f32> = vec![3.0; 6];
        gemm(Out::Add(&mut none), 2, 3, 0, &[], (0, 0), &[], (0, 0));
        assert_eq!(none, vec![3.0; 6], "k = 0 adds nothing");
    }

    /// The actor's row product equals the plain loop over the nonzero entries bit for bit,
    /// at widths that leave a partial vector and column groups of every size (the last row
    /// of W nonzero, so that its partial vector is read), and writes nothing past its
    /// vectors.
    #[test]
    fn row_times_w_equals_the_plain_loop() {
        for (p, c) in [
            (1, 1),
            (20, 100),
            (100, 6),
            (7, 3),
            (13, 37),
            (5, 64),
            (300, 9),
        ] {
            let mut x = data(p, 0.7);
            for q in (0..p - 1).step_by(3) {
                x[q] = 0.0;
            }
            let w = data(p * c, 0.13);
            let b = data(c, 0.5);
            let mut want = b.clone();
            for (q, &xq) in x.iter().enumerate() {
                if xq != 0.0 {
                    for (j, y) in want.iter_mut().enumerate() {
                        *y += xq * w[q * c + j];
                    }
                }
            }
            let mut y = b.clone();
            y.resize(c.div_ceil(4) * 4 + 4, 9.0);
            row_times_w(&mut y, &x, &w, c);
            assert_eq!(&y[..c], &want[..], "{p} x {c}");
            assert!(
                y[c.div_ceil(4) * 4..].iter().all(|&v| v == 9.0),
                "past the vectors"
            );
        }
    }

    #[test]
    fn sum_adds_the_lanes_in_its_order() {
        // SAFETY: the arrays hold the 4 and 3 values read.
        let v = unsafe { V4::load([1e8f32, 1.0, -1e8, 1.0].as_ptr()) };
        assert_eq!(v.sum(), 2.0);
        // SAFETY: as above.
        let padded = unsafe { V4::load_first([1.0f32, 2.0, 3.0].as_ptr(), 3) };
        assert_eq!(padded.sum(), 6.0);
    }
}
