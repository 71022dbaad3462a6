//! A Cheetah-size task buffer of random transitions (obs 20, act 6), shared by the benchmark
//! and profiling examples (`#[path]`-included: it is not an example of its own).

use macaw_core::batch::{TaskBuffer, Trajectory};
use rand::Rng;

/// Observation size of the Cheetah families.
pub const OBS: usize = 20;
/// Action size of the Cheetah families.
pub const ACT: usize = 6;

/// `trajectories` random trajectories of `len` steps (observations and actions in [-1, 1],
/// rewards in [-1, 0], cut by the time limit), discount 0.99.
pub fn random_buffer(rng: &mut impl Rng, trajectories: usize, len: usize) -> TaskBuffer {
    let mut b = TaskBuffer::new(OBS, ACT);
    for _ in 0..trajectories {
        let traj = Trajectory {
            obs: (0..len)
                .map(|_| (0..OBS).map(|_| rng.random_range(-1.0..1.0)).collect())
                .collect(),
            actions: (0..len)
                .map(|_| (0..ACT).map(|_| rng.random_range(-1.0..1.0)).collect())
                .collect(),
            rewards: (0..len).map(|_| rng.random_range(-1.0..0.0)).collect(),
            last_obs: vec![0.0; OBS],
            terminated: false,
        };
        b.push(&traj, 0.99).expect("random trajectory is valid");
    }
    b
}
