//! Adapts a Cheetah-size model in a loop on the fast path (and, first, on the burn reference)
//! and prints the time of each, for a profiler: `perf record target/release/examples/adapt_loop 300`.
use macaw_core::batch::{TaskBuffer, Trajectory};
use macaw_core::{Adapter, Cpu, MacawConfig, MacawModel};
use rand::{Rng, SeedableRng};

fn main() {
    macaw_core::keep_freed_memory();
    let n: usize = std::env::args()
        .nth(1)
        .map_or(300, |s| s.parse().expect("count"));
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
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
    let batch = b.gather(&b.uniform_indices(256, &mut rng));
    let device = Default::default();
    let model = MacawModel::<Cpu>::init("p", 20, 6, MacawConfig::default(), 0, &device).unwrap();
    let adapter = Adapter::new(model.clone());
    let initial = macaw_core::adapt::InitialStates::new(&model.layout, &model.params);
    let tb =
        macaw_core::TaskBatch::<Cpu>::from_host(std::slice::from_ref(&batch), &device).unwrap();
    let t0 = std::time::Instant::now();
    for _ in 0..n {
        let a = macaw_core::adapt::adapt_from(
            &model.layout,
            model.config(),
            &model.params,
            &initial,
            &tb,
            false,
            false,
        );
        std::hint::black_box(macaw_core::Actor::from_thetas(
            &model.layout,
            &a.policy.body.thetas(),
            0,
        ));
    }
    eprintln!(
        "{:.2} ms per adaptation (burn reference)",
        t0.elapsed().as_secs_f64() * 1e3 / n as f64
    );
    let t0 = std::time::Instant::now();
    for _ in 0..n {
        std::hint::black_box(adapter.adapt(&batch, &device).unwrap());
    }
    eprintln!(
        "{:.2} ms per adaptation",
        t0.elapsed().as_secs_f64() * 1e3 / n as f64
    );
}
