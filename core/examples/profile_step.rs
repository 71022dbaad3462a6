//! Runs second-order meta-steps at Cheetah sizes in a loop, for a profiler:
//! `perf record -g target/release/examples/profile_step 20` (first-order steps with a second
//! argument `first`).
use macaw_core::batch::{sample_meta_batch, MetaBatch, TaskBatch, TaskBuffer};
use macaw_core::{Cpu, MacawConfig, MacawModel, MetaLearner};
use rand::SeedableRng;

#[path = "support/random_buffer.rs"]
mod support;
use support::{random_buffer, ACT, OBS};

fn main() {
    macaw_core::tune_allocator();
    let steps: usize = std::env::args()
        .nth(1)
        .map_or(20, |s| s.parse().expect("steps"));
    let mut config = MacawConfig::default();
    if std::env::args().nth(2).as_deref() == Some("first") {
        config.outer.meta_gradient = macaw_core::MetaGradient::FirstOrder;
    }
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    let bufs: Vec<TaskBuffer> = (0..5).map(|_| random_buffer(&mut rng, 1, 400)).collect();
    let device = Default::default();
    let model = MacawModel::<Cpu>::init("profile", OBS, ACT, config.clone(), 0, &device).unwrap();
    let mut learner = MetaLearner::new(model.layout, config, model.params).unwrap();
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
