//! Runs second-order meta-steps at Cheetah sizes in a loop, for a profiler:
//! `perf record -g target/release/examples/profile_step 20`.
use macaw_core::batch::{sample_meta_batch, MetaBatch, TaskBatch, TaskBuffer, Trajectory};
use macaw_core::{Cpu, MacawConfig, MacawModel, MetaLearner};
use rand::{Rng, SeedableRng};

fn main() {
    macaw_core::keep_freed_memory();
    let steps: usize = std::env::args()
        .nth(1)
        .map_or(20, |s| s.parse().expect("steps"));
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    let bufs: Vec<TaskBuffer> = (0..5)
        .map(|_| {
            let mut b = TaskBuffer::new(20, 6);
            let traj = Trajectory {
                obs: (0..400)
                    .map(|_| (0..20).map(|_| rng.random_range(-1.0..1.0)).collect())
                    .collect(),
                actions: (0..400)
                    .map(|_| (0..6).map(|_| rng.random_range(-1.0..1.0)).collect())
                    .collect(),
                rewards: (0..400).map(|_| rng.random_range(-1.0..0.0)).collect(),
                last_obs: vec![0.0; 20],
                terminated: false,
            };
            b.push(&traj, 0.99).unwrap();
            b
        })
        .collect();
    let device = Default::default();
    let model =
        MacawModel::<Cpu>::init("profile", 20, 6, MacawConfig::default(), 0, &device).unwrap();
    let mut learner = MetaLearner::new(model.layout, MacawConfig::default(), model.params).unwrap();
    let t0 = std::time::Instant::now();
    for _ in 0..steps {
        let MetaBatch { inner, outer, .. } =
            sample_meta_batch(&bufs, 5, 256, 256, &mut rng).unwrap();
        let inner = TaskBatch::<Cpu>::from_host(&inner, &device).unwrap();
        let outer = TaskBatch::<Cpu>::from_host(&outer, &device).unwrap();
        learner.step(&inner, &outer).unwrap();
    }
    eprintln!(
        "{:.1} ms per step",
        t0.elapsed().as_secs_f64() * 1e3 / steps as f64
    );
}
