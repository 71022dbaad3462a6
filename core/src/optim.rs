//! Adam with one learning rate per tensor (MACAW uses three groups), PyTorch's formula and
//! defaults. burn's optimisers work on `Module`s with one learning rate per call; ours is a
//! flat parameter list, and the update is one fused pass over host memory per tensor (the
//! step is memory-bound: read p, g, m, v once, write p, m, v once), split over the cores on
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

/// Runs `f` on matching chunks of the slices, on several threads where there are threads.
fn for_chunks(
    p: &mut [f32],
    g: &[f32],
    m: &mut [f32],
    v: &mut [f32],
    f: impl Fn(&mut [f32], &[f32], &mut [f32], &mut [f32]) + Sync,
) {
    #[cfg(not(target_family = "wasm"))]
    {
        let threads = std::thread::available_parallelism()
            .map_or(1, |n| n.get())
            .min(8);
        if threads > 1 && p.len() >= 1 << 16 {
            let chunk = p.len().div_ceil(threads);
            std::thread::scope(|s| {
                for (((p, g), m), v) in p
                    .chunks_mut(chunk)
                    .zip(g.chunks(chunk))
                    .zip(m.chunks_mut(chunk))
                    .zip(v.chunks_mut(chunk))
                {
                    let f = &f;
                    s.spawn(move || f(p, g, m, v));
                }
            });
            return;
        }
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
                |p, g, m, v| {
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
