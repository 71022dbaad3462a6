//! A weight-transform matrix `W [P, c]` stored by blocks of its columns, for adaptation's
//! step of one task. In that step `z' = z - a_z g W`, and the entry `k` of `g W` needs only
//! column `k` of W. So the step can go through W one block of columns at a time: the block's
//! part of `g W` (a pass over the block, from memory), then the block's part of `W z'` (a
//! second pass over the same block, which a core's own cache holds: 8 columns of a 10,100 x
//! 100 matrix are about 320 KB). Stored by rows, W must be read twice over its whole size,
//! and the second pass comes mostly from memory as well (README, Performance).
//!
//! Layout: blocks of [`COLS`] columns; within a block, groups of 8 rows, each stored column
//! by column (8 consecutive values are one column of 8 rows: an AVX2 vector). Rows and
//! columns past P and c are zero.

use std::any::TypeId;

use super::kernels::{self, Real};
use super::simd4::V4;
use super::skinny::{as_f32, as_f32_mut};
use crate::config::LayerKind;
use crate::layout::ModelLayout;

/// Columns per block.
pub const COLS: usize = 8;
/// Rows per group (one vector of f32 lanes).
const ROWS: usize = 8;

/// `W [P, c]` by blocks of columns (see the module documentation).
#[derive(Clone, Debug)]
pub struct ColumnBlocks<R: Real> {
    data: Vec<R>,
    p: usize,
    c: usize,
}

impl<R: Real> ColumnBlocks<R> {
    /// The blocks of `w` (`[p, c]`, by rows).
    pub fn new(w: &[R], p: usize, c: usize) -> Self {
        assert_eq!(
            w.len(),
            p * c,
            "ColumnBlocks: W holds {} values, not {p} x {c}",
            w.len()
        );
        let groups = p.div_ceil(ROWS);
        let mut data = vec![R::zero(); c.div_ceil(COLS) * groups * COLS * ROWS];
        // Tile by tile (8 rows x 8 columns, one group of one block), so that both W and the
        // blocks are read and written a few cache lines at a time.
        for (group, rows) in w.chunks(ROWS * c.max(1)).enumerate() {
            for block in 0..c.div_ceil(COLS) {
                let tile = &mut data[(block * groups + group) * COLS * ROWS..][..COLS * ROWS];
                let cols = (c - block * COLS).min(COLS);
                for (r, row) in rows.chunks_exact(c).enumerate() {
                    let src = &row[block * COLS..block * COLS + cols];
                    for (col, &v) in src.iter().enumerate() {
                        tile[col * ROWS + r] = v;
                    }
                }
            }
        }
        Self { data, p, c }
    }

    /// Rows P and columns c of W.
    pub fn shape(&self) -> (usize, usize) {
        (self.p, self.c)
    }

    /// `d = g W` (`[c]`, for one row `g [P]`) and `W v` (`[P]`), where `v_k = v_of(k, d_k)`:
    /// block by block, each block's part of `W v` right after its part of `d`.
    pub fn times_then_back(
        &self,
        g: &[R],
        mut v_of: impl FnMut(usize, R) -> R,
    ) -> (Vec<R>, Vec<R>) {
        let (p, c) = (self.p, self.c);
        assert_eq!(
            g.len(),
            p,
            "ColumnBlocks: g holds {} values, not {p}",
            g.len()
        );
        let groups = p.div_ceil(ROWS);
        let mut padded = Vec::with_capacity(groups * ROWS);
        padded.extend_from_slice(g);
        padded.resize(groups * ROWS, R::zero());
        let mut d = vec![R::zero(); c];
        let mut wv = vec![R::zero(); groups * ROWS];
        #[cfg(target_arch = "x86_64")]
        if TypeId::of::<R>() == TypeId::of::<f32>() && kernels::has_avx2_fma() {
            // SAFETY: the CPU has AVX2 and FMA; R is f32 (checked), so the casts reinterpret
            // f32 storage as f32; the sizes are those `new` and the lines above made.
            unsafe {
                avx2::times_then_back(
                    as_f32(&self.data),
                    groups,
                    c,
                    as_f32(&padded),
                    &mut |k, x| to_f32(v_of(k, from_f32(x))),
                    as_f32_mut(&mut d),
                    as_f32_mut(&mut wv),
                );
            }
            wv.truncate(p);
            return (d, wv);
        }
        if super::simd4::IN_USE && TypeId::of::<R>() == TypeId::of::<f32>() {
            simd4_times_then_back(
                as_f32(&self.data),
                groups,
                c,
                as_f32(&padded),
                &mut |k, x| to_f32(v_of(k, from_f32(x))),
                as_f32_mut(&mut d),
                as_f32_mut(&mut wv),
            );
            wv.truncate(p);
            return (d, wv);
        }
        let block_len = groups * COLS * ROWS;
        for (block, w) in self.data.chunks_exact(block_len.max(1)).enumerate() {
            let cols = (c - block * COLS).min(COLS);
            let mut acc = [[R::zero(); ROWS]; COLS];
            for (group, gv) in w.chunks_exact(COLS * ROWS).zip(padded.chunks_exact(ROWS)) {
                for (a, col) in acc.iter_mut().zip(group.chunks_exact(ROWS)) {
                    for ((a, &x), &gi) in a.iter_mut().zip(col).zip(gv) {
                        *a += gi * x;
                    }
                }
            }
            let mut v = [R::zero(); COLS];
            for k in 0..cols {
                let dk = kernels::sum(&acc[k]);
                d[block * COLS + k] = dk;
                v[k] = v_of(block * COLS + k, dk);
            }
            for (group, out) in w.chunks_exact(COLS * ROWS).zip(wv.chunks_exact_mut(ROWS)) {
                for (col, &vk) in group.chunks_exact(ROWS).zip(&v) {
                    for (o, &x) in out.iter_mut().zip(col) {
                        *o += vk * x;
                    }
                }
            }
        }
        wv.truncate(p);
        (d, wv)
    }
}

/// The column blocks of every weight-transform layer's W^wt (value, policy body and head), by
/// parameter index (`None` for the other tensors).
pub fn of_model<R: Real>(layout: &ModelLayout, params: &[Vec<R>]) -> Vec<Option<ColumnBlocks<R>>> {
    let mut blocks = vec![None; params.len()];
    let mlps = [
        Some(&layout.value),
        Some(&layout.policy),
        layout.head.as_ref(),
    ];
    for l in mlps.into_iter().flatten().flat_map(|m| &m.layers) {
        if l.kind == LayerKind::WeightTransform {
            let [p, c] = layout.tensors[l.w].shape;
            blocks[l.w] = Some(ColumnBlocks::new(&params[l.w], p, c));
        }
    }
    blocks
}

/// Whether column blocks make adaptation's step faster here: where the AVX2 kernel runs, and
/// in wasm with SIMD ([`super::simd4`]); elsewhere the step reads W by rows, and no copy of W
/// is kept.
pub fn worthwhile() -> bool {
    #[cfg(target_arch = "x86_64")]
    return kernels::has_avx2_fma();
    #[cfg(not(target_arch = "x86_64"))]
    super::simd4::IN_USE
}

fn to_f32<R: Real>(x: R) -> f32 {
    x.to_f64() as f32
}

fn from_f32<R: Real>(x: f32) -> R {
    R::from_f64(x as f64)
}

/// [`ColumnBlocks::times_then_back`] on vectors of four lanes ([`V4`]: wasm SIMD in the
/// browser), arguments as for the AVX2 kernel. A group's 8 rows are two vectors: in the pass
/// for `g W`, lane r of column k's accumulator sums the rows r mod 4 (the group's first
/// vector, then its second); in the pass for `W v`, each vector of the output sums the even
/// and the odd columns in two chains, then adds them.
// The register blocks are arrays indexed by constant loop bounds, which the compiler unrolls
// into registers; iterators over them would hide that.
#[allow(clippy::needless_range_loop)]
fn simd4_times_then_back(
    data: &[f32],
    groups: usize,
    c: usize,
    g: &[f32],
    v_of: &mut dyn FnMut(usize, f32) -> f32,
    d: &mut [f32],
    wv: &mut [f32],
) {
    let block_len = groups * COLS * ROWS;
    assert!(data.len() >= c.div_ceil(COLS) * block_len);
    assert!(g.len() >= groups * ROWS && wv.len() >= groups * ROWS && d.len() >= c);
    let (g, out) = (g.as_ptr(), wv.as_mut_ptr());
    for block in 0..c.div_ceil(COLS) {
        // SAFETY: the asserts above bound every index: block `block` of `data` holds `groups`
        // groups of COLS x ROWS values; g and wv hold groups x ROWS values.
        unsafe {
            let w = data.as_ptr().add(block * block_len);
            let mut acc = [V4::zero(); COLS];
            for group in 0..groups {
                let (g0, g1) = (
                    V4::load(g.add(group * ROWS)),
                    V4::load(g.add(group * ROWS + 4)),
                );
                let at = w.add(group * COLS * ROWS);
                for k in 0..COLS {
                    let col = at.add(k * ROWS);
                    acc[k] = acc[k].mul_add(g0, V4::load(col));
                    acc[k] = acc[k].mul_add(g1, V4::load(col.add(4)));
                }
            }
            let mut v = [V4::zero(); COLS];
            for k in 0..COLS.min(c - block * COLS) {
                let dk = acc[k].sum();
                d[block * COLS + k] = dk;
                v[k] = V4::splat(v_of(block * COLS + k, dk));
            }
            for group in 0..groups {
                let at = w.add(group * COLS * ROWS);
                let o = out.add(group * ROWS);
                let (mut even0, mut even1) = (V4::load(o), V4::load(o.add(4)));
                let (mut odd0, mut odd1) = (V4::zero(), V4::zero());
                for k in (0..COLS).step_by(2) {
                    let (col, next) = (at.add(k * ROWS), at.add((k + 1) * ROWS));
                    even0 = even0.mul_add(v[k], V4::load(col));
                    even1 = even1.mul_add(v[k], V4::load(col.add(4)));
                    odd0 = odd0.mul_add(v[k + 1], V4::load(next));
                    odd1 = odd1.mul_add(v[k + 1], V4::load(next.add(4)));
                }
                (even0 + odd0).store(o);
                (even1 + odd1).store(o.add(4));
            }
        }
    }
}

// The register blocks are arrays indexed by constant loop bounds, which the compiler unrolls
// into registers; iterators over them would hide that.
#[cfg(target_arch = "x86_64")]
#[allow(clippy::needless_range_loop)]
mod avx2 {
    use super::super::skinny::avx2::hsum;
    use super::{COLS, ROWS};
    use std::arch::x86_64::*;

    /// See [`super::ColumnBlocks::times_then_back`]: `data` holds the blocks of `groups`
    /// groups each, `g` and `wv` `groups * 8` values (`wv` zero), `d` c values.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn times_then_back(
        data: &[f32],
        groups: usize,
        c: usize,
        g: &[f32],
        v_of: &mut dyn FnMut(usize, f32) -> f32,
        d: &mut [f32],
        wv: &mut [f32],
    ) {
        let block_len = groups * COLS * ROWS;
        assert!(data.len() >= c.div_ceil(COLS) * block_len);
        assert!(g.len() >= groups * ROWS && wv.len() >= groups * ROWS && d.len() >= c);
        let (g, out) = (g.as_ptr(), wv.as_mut_ptr());
        for block in 0..c.div_ceil(COLS) {
            let w = data.as_ptr().add(block * block_len);
            // g W for the block's columns: lane r of acc[k] sums the rows r mod 8.
            let mut acc = [_mm256_setzero_ps(); COLS];
            for group in 0..groups {
                let gv = _mm256_loadu_ps(g.add(group * ROWS));
                let at = w.add(group * COLS * ROWS);
                for k in 0..COLS {
                    acc[k] = _mm256_fmadd_ps(gv, _mm256_loadu_ps(at.add(k * ROWS)), acc[k]);
                }
            }
            let mut v = [_mm256_setzero_ps(); COLS];
            for k in 0..COLS.min(c - block * COLS) {
                let dk = hsum(acc[k]);
                d[block * COLS + k] = dk;
                v[k] = _mm256_set1_ps(v_of(block * COLS + k, dk));
            }
            // W v for the block's columns, from the cache: two chains of sums per group.
            for group in 0..groups {
                let at = w.add(group * COLS * ROWS);
                let mut even = _mm256_loadu_ps(out.add(group * ROWS));
                let mut odd = _mm256_setzero_ps();
                for k in (0..COLS).step_by(2) {
                    even = _mm256_fmadd_ps(v[k], _mm256_loadu_ps(at.add(k * ROWS)), even);
                    let next = _mm256_loadu_ps(at.add((k + 1) * ROWS));
                    odd = _mm256_fmadd_ps(v[k + 1], next, odd);
                }
                _mm256_storeu_ps(out.add(group * ROWS), _mm256_add_ps(even, odd));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check<R: Real>(p: usize, c: usize, tol: f64) {
        let w: Vec<R> = (0..p * c)
            .map(|i| R::from_f64(((i * 37 % 101) as f64 - 50.0) * 0.01))
            .collect();
        let g: Vec<R> = (0..p)
            .map(|i| R::from_f64(((i * 13) as f64).sin()))
            .collect();
        let z: Vec<f64> = (0..c).map(|k| (k as f64 * 0.7).cos()).collect();
        let blocks = ColumnBlocks::new(&w, p, c);
        let (d, wv) = blocks.times_then_back(&g, |k, dk| R::from_f64(z[k]) - dk * R::from_f64(0.5));
        let wf = |q: usize, k: usize| w[q * c + k].to_f64();
        let d_exact: Vec<f64> = (0..c)
            .map(|k| (0..p).map(|q| g[q].to_f64() * wf(q, k)).sum())
            .collect();
        for (k, (got, exact)) in d.iter().zip(&d_exact).enumerate() {
            let err = (got.to_f64() - exact).abs();
            assert!(
                err <= tol * (1.0 + exact.abs()),
                "d[{k}] off by {err:e} ({p} x {c})"
            );
        }
        let v: Vec<f64> = (0..c).map(|k| z[k] - d[k].to_f64() * 0.5).collect();
        assert_eq!(wv.len(), p);
        for (q, got) in wv.iter().enumerate() {
            let exact: f64 = (0..c).map(|k| wf(q, k) * v[k]).sum();
            let err = (got.to_f64() - exact).abs();
            assert!(
                err <= tol * (1.0 + exact.abs()),
                "W v [{q}] off by {err:e} ({p} x {c})"
            );
        }
    }

    /// The kernel of the browser (run here on the array form of its vectors) against the
    /// exact products, at the sizes of the test below.
    #[test]
    fn simd4_kernel_equals_the_products_by_rows() {
        for (p, c) in [(1, 1), (7, 3), (37, 13), (64, 16), (10_100, 100)] {
            let w: Vec<f32> = (0..p * c)
                .map(|i| ((i * 37 % 101) as f32 - 50.0) * 0.01)
                .collect();
            let g: Vec<f32> = (0..p).map(|i| ((i * 13) as f32).sin()).collect();
            let blocks = ColumnBlocks::new(&w, p, c);
            let groups = p.div_ceil(ROWS);
            let mut padded = g.clone();
            padded.resize(groups * ROWS, 0.0);
            let (mut d, mut wv) = (vec![0.0f32; c], vec![0.0f32; groups * ROWS]);
            let z = |k: usize| (k as f32 * 0.7).cos();
            let mut v_of = |k: usize, dk: f32| z(k) - dk * 0.5;
            simd4_times_then_back(&blocks.data, groups, c, &padded, &mut v_of, &mut d, &mut wv);
            for k in 0..c {
                let exact: f64 = (0..p).map(|q| g[q] as f64 * w[q * c + k] as f64).sum();
                let err = (d[k] as f64 - exact).abs();
                assert!(err <= 1e-4 * (1.0 + exact.abs()), "d[{k}] off by {err:e}");
            }
            for q in 0..p {
                let exact: f64 = (0..c)
                    .map(|k| w[q * c + k] as f64 * (z(k) - d[k] * 0.5) as f64)
                    .sum();
                let err = (wv[q] as f64 - exact).abs();
                assert!(
                    err <= 1e-4 * (1.0 + exact.abs()),
                    "W v [{q}] off by {err:e}"
                );
            }
            assert!(wv[p..].iter().all(|&v| v == 0.0), "padding rows stay 0");
        }
    }

    #[test]
    fn times_then_back_equals_the_products_by_rows() {
        // Sizes that fill no block or group exactly, and the Cheetah size (10,100 x 100).
        for (p, c) in [(1, 1), (7, 3), (37, 13), (64, 16), (10_100, 100)] {
            check::<f32>(p, c, 1e-4);
            check::<f64>(p, c, 1e-12);
        }
    }
}
