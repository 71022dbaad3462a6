//! Adam with one learning rate per tensor (MACAW uses three groups), PyTorch's formula and
//! defaults. burn's optimisers work on `Module`s with one learning rate per call; ours is a
//! flat parameter list, and the update is one fused pass over host memory per tensor (the
//! step is memory-bound: read p, g, m, v once, write p, m, v once), shared by the cores on
//! native targets.

use crate::config::AdamConfig;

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
/// both cores share the work ([`crate::fast::parallel`]; elementwise, so the result does not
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
        crate::fast::parallel::join(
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
        crate::fast::parallel::on_pool(|| self.update_here(params, grads));
    }

    fn update_here(&mut self, params: &mut [Vec<f32>], grads: &[Vec<f32>]) {
        self.step += 1;
        let (b1, b2, eps) = (
            self.config.beta1 as f32,
            self.config.beta2 as f32,
            self.config.eps as f32,
        );
        let bias1 = 1.0 - self.config.beta1.powi(self.step as i32);
        let bias2_sqrt = ((1.0 - self.config.beta2.powi(self.step as i32)).sqrt()) as f32;
        for (i, p) in params.iter_mut().enumerate() {
            let lr = self.lrs[i];
            // A frozen tensor (lr 0) keeps its values: p - 0 * finite = p. No branch in the
            // loop, so it vectorises.
            let step = (lr / bias1) as f32;
            for_chunks(
                p,
                &grads[i],
                &mut self.m[i],
                &mut self.v[i],
                &|p, g, m, v| {
                    for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut())
                    {
                        *m = b1 * *m + (1.0 - b1) * g;
                        *v = b2 * *v + (1.0 - b2) * g * g;
                        *p -= step * *m / (v.sqrt() / bias2_sqrt + eps);
                    }
                },
            );
        }
    }
}
