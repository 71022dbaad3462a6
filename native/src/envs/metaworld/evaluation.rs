//! Meta-World's side of the evaluation protocol: one deterministic episode of every task at
//! once on a pool with one slot per task.

use super::{EpisodeStart, MetaWorld, MetaWorldError, MetaWorldStep, ACT_DIM, OBS_DIM};

/// One episode on every slot of `pool` at once, what an evaluation round steps: slot `i`
/// runs `tasks[i]` from the setup [`MetaWorld::held_out_setup`]`(round)` and reset seed
/// `seed`, acting with `act(i, obs, action)`, the action then clamped to [-1, 1]. Slot `i`'s
/// reward is added to `returns[i]` step by step; the result says per slot whether the task's
/// success test held at some step.
pub fn evaluation_round<E: From<MetaWorldError>>(
    pool: &mut MetaWorld,
    tasks: &[usize],
    round: usize,
    seed: u64,
    returns: &mut [f64],
    mut act: impl FnMut(usize, &[f32], &mut [f32]) -> Result<(), E>,
) -> Result<Vec<bool>, E> {
    let n = tasks.len();
    let starts: Vec<EpisodeStart> = tasks
        .iter()
        .map(|&task| EpisodeStart {
            task,
            setup: pool.held_out_setup(round),
            seed,
        })
        .collect();
    let mut out = MetaWorldStep::default();
    let mut actions = vec![0.0f32; n * ACT_DIM];
    let mut obs = vec![0.0f32; OBS_DIM];
    pool.reset(&starts, &mut out)?;
    let mut succeeded = vec![false; n];
    while !out.truncated {
        for i in 0..n {
            out.obs_f32(i, &mut obs);
            let a = &mut actions[i * ACT_DIM..][..ACT_DIM];
            act(i, &obs, a)?;
            a.iter_mut().for_each(|x| *x = x.clamp(-1.0, 1.0));
        }
        pool.step(&actions, &mut out)?;
        for i in 0..n {
            returns[i] += out.rewards[i];
            succeeded[i] |= out.success[i];
        }
    }
    Ok(succeeded)
}
