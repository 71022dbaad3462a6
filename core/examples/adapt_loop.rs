//! Adapts a Cheetah-size model in a loop on the host engine (and, first, on the burn reference)
//! and prints the time of each, for a profiler: `perf record target/release/examples/adapt_loop 300`
//! (only the host engine with a second argument `fast`). A third argument pauses that many
//! microseconds before each host-engine adaptation and prints the spread of the single
//! adaptations (the first ones, and percentiles): adaptations that follow a pause, as in a
//! browser or an evaluation, take longer than back-to-back ones on this machine.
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
        let a = macaw_core::adapt::adapt(
            &model.layout,
            model.config(),
            &model.params,
            &initial,
            &tb,
            Default::default(),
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
    let pause_us: Option<u64> = std::env::args().nth(3).map(|s| s.parse().expect("pause"));
    if let Some(pause) = pause_us {
        let mut ms: Vec<f64> = (0..n)
            .map(|_| {
                std::thread::sleep(std::time::Duration::from_micros(pause));
                let t0 = std::time::Instant::now();
                std::hint::black_box(adapter.adapt(&batch).unwrap());
                t0.elapsed().as_secs_f64() * 1e3
            })
            .collect();
        let first: Vec<String> = ms.iter().take(8).map(|t| format!("{t:.2}")).collect();
        ms.sort_by(f64::total_cmp);
        let at = |q: f64| ms[((n - 1) as f64 * q) as usize];
        eprintln!(
            "pause {pause} us: first adaptations {} ms; p10 {:.2} / p50 {:.2} / p90 {:.2} ms",
            first.join(" "),
            at(0.1),
            at(0.5),
            at(0.9)
        );
        return;
    }
    let t0 = std::time::Instant::now();
    for _ in 0..n {
        std::hint::black_box(adapter.adapt(&batch).unwrap());
    }
    eprintln!(
        "{:.2} ms per adaptation",
        t0.elapsed().as_secs_f64() * 1e3 / n as f64
    );
}
