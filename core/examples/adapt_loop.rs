//! Adapts a Cheetah-size model in a loop on the fast path (and, first, on the burn reference)
//! and prints the time of each, for a profiler: `perf record target/release/examples/adapt_loop 300`
//! (only the fast path with a second argument `fast`).
use macaw_core::{Adapter, Cpu, MacawConfig, MacawModel};
use rand::SeedableRng;

#[path = "support/random_buffer.rs"]
mod support;
use support::{random_buffer, ACT, OBS};

fn main() {
    macaw_core::tune_allocator();
    let n: usize = std::env::args()
        .nth(1)
        .map_or(300, |s| s.parse().expect("count"));
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    let b = random_buffer(&mut rng, 1, 400);
    let batch = b.gather(&b.uniform_indices(256, &mut rng));
    let device = Default::default();
    let model = MacawModel::<Cpu>::init("p", OBS, ACT, MacawConfig::default(), 0, &device).unwrap();
    let adapter = Adapter::new(model.clone());
    let initial = macaw_core::adapt::InitialStates::new(&model.layout, &model.params);
    let tb =
        macaw_core::TaskBatch::<Cpu>::from_host(std::slice::from_ref(&batch), &device).unwrap();
    let reference = std::env::args().nth(2).as_deref() != Some("fast");
    let t0 = std::time::Instant::now();
    for _ in 0..if reference { n } else { 0 } {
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
    if reference {
        eprintln!(
            "{:.2} ms per adaptation (burn reference)",
            t0.elapsed().as_secs_f64() * 1e3 / n as f64
        );
    }
    let t0 = std::time::Instant::now();
    for _ in 0..n {
        std::hint::black_box(adapter.adapt(&batch, &device).unwrap());
    }
    eprintln!(
        "{:.2} ms per adaptation",
        t0.elapsed().as_secs_f64() * 1e3 / n as f64
    );
}
