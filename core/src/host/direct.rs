//! Parts of adaptation computed outside the tape, on plain arrays: where no gradient is wanted
//! (a [`super::graph::Graph`] without gradients, or the advantages, which are constants), the
//! same operations can run as independent parts on both cores. Each function computes what
//! its tape counterpart computes, in the same order of operations (except a step through
//! column blocks, which sums in another order: `step_values`).

use super::column_blocks::ColumnBlocks;
use super::kernels::{self, Real};
use super::tape;
use crate::layout::MlpSpec;

/// `sum_k f_k d_k` with each row of `d_k` scaled by its factor in `f_k` (one per row), in one
/// pass.
pub(crate) fn rows_scaled<R: Real>(terms: &[(&[R], &[R])]) -> Vec<R> {
    let (d0, f0) = terms[0];
    let d = d0.len() / f0.len().max(1);
    let mut out = vec![R::zero(); d0.len()];
    for &(x, f) in terms {
        assert_eq!(
            (x.len(), f.len()),
            (d0.len(), f0.len()),
            "rows_scaled shapes"
        );
        kernels::wide(
            #[inline(always)]
            || {
                for ((o, x), &f) in out.chunks_exact_mut(d).zip(x.chunks_exact(d)).zip(f) {
                    o.iter_mut().zip(x).for_each(|(o, &x)| *o += f * x);
                }
            },
        );
    }
    out
}

/// The output of an MLP as [`super::graph::Graph::forward`] computes it (the same products,
/// ReLU between layers), outside the tape: `x` holds `[t, n, d_in]` values, `thetas` each
/// layer's values `[tt, 1, P]` with their `tt` (1: shared by the tasks, or t).
pub(crate) fn forward_values<R: Real>(
    spec: &MlpSpec,
    thetas: &[(&[R], usize)],
    x: &[R],
    t: usize,
    n: usize,
) -> Vec<R> {
    let mut h = Vec::new();
    for (i, (l, &(theta, tt))) in spec.layers.iter().zip(thetas).enumerate() {
        let input = if i == 0 { x } else { &h };
        let mut out = tape::affine_values(input, theta, [t, tt, n], l.d_in, l.d_out);
        if i + 1 < spec.layers.len() {
            kernels::wide(
                #[inline(always)]
                || {
                    out.iter_mut()
                        .for_each(|a| *a = if *a > R::zero() { *a } else { R::zero() })
                },
            );
        }
        h = out;
    }
    h
}

/// What one SGD step of a weight-transform layer without corrections reads: `W [P, c]`, the
/// gradient `g [t, 1, P]`, the state's `z`, `b` and `W z` (each with its number of rows, 1 or
/// t) and the step sizes `(a_z, a_w, a_b)`.
pub(crate) struct StepInputs<'a, R: Real> {
    /// W^wt, `[P, c]` values.
    pub w: &'a [R],
    /// Rows of W^wt.
    pub p: usize,
    /// W^wt by blocks of columns, where kept: then a one-task step goes through it block by
    /// block ([`ColumnBlocks::times_then_back`]), reading W^wt once from memory.
    pub blocks: Option<&'a ColumnBlocks<R>>,
    /// dL/dtheta, `[t, 1, P]`.
    pub g: &'a [R],
    /// z `[1 or t, 1, c]` and its rows.
    pub z: (&'a [R], usize),
    /// b `[1 or t, 1, P]` and its rows.
    pub b: (&'a [R], usize),
    /// W z `[1 or t, 1, P]` and its rows.
    pub wz: (&'a [R], usize),
    /// Step sizes softplus(raw): a_z, a_w, a_b.
    pub steps: [R; 3],
    /// The first-order form of W z' (see [`super::graph::Graph::step_layer`]).
    pub first_order: bool,
}

/// The state after the step, `[t, 1, ...]` values each.
pub(crate) struct StepValues<R: Real> {
    /// theta' = W z' + b' - a_w (z . z') g.
    pub theta: Vec<R>,
    /// z' = z - a_z g W.
    pub z: Vec<R>,
    /// b' = b - a_b g.
    pub b: Vec<R>,
    /// W z'.
    pub wz: Vec<R>,
}

/// One SGD step of a weight-transform layer without corrections, as its twin
/// [`super::graph::Graph::step_layer`] computes it on the tape (two passes over W^wt). With
/// column blocks and one task, the two passes go block by block: the same values up to the
/// order of the sums in `g W` and `W z'`.
pub(crate) fn step_values<R: Real>(s: &StepInputs<'_, R>) -> StepValues<R> {
    let p = s.p;
    let c = s.w.len() / p.max(1);
    let t = s.g.len() / p.max(1);
    let [a_z, a_w, a_b] = s.steps;
    let row = |(v, rows): (&[R], usize), j: usize, width: usize| -> std::ops::Range<usize> {
        let k = if rows == 1 { 0 } else { j };
        assert!(rows == 1 || rows == t, "step_values rows {rows} of {t}");
        assert!(v.len() >= (k + 1) * width, "step_values input too short");
        k * width..(k + 1) * width
    };
    // dz = g W, z' = z - a_z dz, and W z' (first order: W z - a_z (W dz)).
    let next_z = |z: R, d: R| z - d * a_z;
    let (dz, w_next) = match (s.blocks, t) {
        (Some(blocks), 1) => {
            assert_eq!(
                blocks.shape(),
                (p, c),
                "step_values: column blocks of another W"
            );
            let z_old = &s.z.0[row(s.z, 0, c)];
            let v_of = |k: usize, d: R| {
                if s.first_order {
                    d
                } else {
                    next_z(z_old[k], d)
                }
            };
            let (dz, w_next) = blocks.times_then_back(s.g, v_of);
            (dz, Some(w_next))
        }
        _ => (tape::g_times_w_values(s.w, s.g, t, p, c), None),
    };
    let mut z = Vec::with_capacity(t * c);
    let mut b = Vec::with_capacity(t * p);
    for j in 0..t {
        let z_old = &s.z.0[row(s.z, j, c)];
        z.extend(
            z_old
                .iter()
                .zip(&dz[j * c..(j + 1) * c])
                .map(|(&z, &d)| next_z(z, d)),
        );
        let b_old = &s.b.0[row(s.b, j, p)];
        b.extend(
            b_old
                .iter()
                .zip(&s.g[j * p..(j + 1) * p])
                .map(|(&b, &g)| b - g * a_b),
        );
    }
    let wz = match (s.first_order, w_next) {
        (false, Some(wz)) => wz,
        (false, None) => tape::w_times_rows_values(s.w, &z, t, p, c),
        (true, w_dz) => {
            let wdz = w_dz.unwrap_or_else(|| tape::w_times_rows_values(s.w, &dz, t, p, c));
            let mut wz = Vec::with_capacity(t * p);
            for j in 0..t {
                let old = &s.wz.0[row(s.wz, j, p)];
                let wdz = &wdz[j * p..(j + 1) * p];
                wz.extend(old.iter().zip(wdz).map(|(&a, &d)| a - d * a_z));
            }
            wz
        }
    };
    let mut theta = Vec::with_capacity(t * p);
    for j in 0..t {
        let z_old = &s.z.0[row(s.z, j, c)];
        let dot = kernels::sum(
            &z_old
                .iter()
                .zip(&z[j * c..(j + 1) * c])
                .map(|(&a, &b)| a * b)
                .collect::<Vec<_>>(),
        );
        let coef = dot * a_w;
        let range = j * p..(j + 1) * p;
        let parts = wz[range.clone()].iter().zip(&b[range.clone()]);
        theta.extend(
            parts
                .zip(&s.g[range])
                .map(|((&wz, &b), &g)| (wz + b) - g * coef),
        );
    }
    StepValues { theta, z, b, wz }
}
