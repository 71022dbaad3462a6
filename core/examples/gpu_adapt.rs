//! Adaptation at Cheetah sizes (standard configuration, one value and one policy step on 256
//! transitions) on each way the project runs it: the host engine on the CPU ([`Adapter`], what
//! the page's CPU backend and evaluation use), burn's implementation on the CPU and burn's
//! implementation on the GPU ([`TensorAdapter`], what the page's WebGPU backend uses; batch
//! upload and read-back of the adapted policy included).
//!
//! `cargo run --release -p macaw-core --features wgpu --example gpu_adapt [-- --reps N]`
//! (a software driver such as lavapipe works, and shows what such drivers cost).

use std::time::Instant;

use macaw_core::gpu::{self, Gpu};
use macaw_core::{Adapter, Cpu, MacawConfig, MacawModel, Params, TensorAdapter};

use rand::SeedableRng;

#[path = "support/random_buffer.rs"]
mod support;
use support::{random_buffer, ACT, OBS};

/// Median, min and max of `reps` timings of `f` in milliseconds (after two warm-up calls).
fn time_ms(reps: usize, mut f: impl FnMut()) -> [f64; 3] {
    f();
    f();
    let mut t: Vec<f64> = (0..reps)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(f64::total_cmp);
    [t[t.len() / 2], t[0], t[t.len() - 1]]
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let reps: usize = args
        .iter()
        .position(|a| a == "--reps")
        .and_then(|i| args.get(i + 1))
        .map_or(10, |r| r.parse().expect("--reps N"));
    let adapter = match gpu::adapter() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(1);
        }
    };
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    let buffer = random_buffer(&mut rng, 5, 200);
    let batch = buffer.gather(&buffer.uniform_indices(256, &mut rng));
    let model = MacawModel::<Cpu>::init(
        "bench",
        OBS,
        ACT,
        MacawConfig::default(),
        0,
        &Default::default(),
    )
    .unwrap();
    let device = gpu::device().unwrap();
    let on_gpu = MacawModel::<Gpu> {
        info: model.info.clone(),
        layout: model.layout.clone(),
        params: Params::from_host(&model.layout, &model.params.to_host(), &device),
    };
    let fast = Adapter::new(model.clone());
    let burn_cpu = TensorAdapter::new(model, &Default::default());
    let burn_gpu = TensorAdapter::new(on_gpu, &device);
    let rows = [
        (
            "host engine, CPU",
            time_ms(reps, || {
                fast.adapt(&batch).unwrap();
            }),
        ),
        (
            "burn, CPU (flex)",
            time_ms(reps, || {
                futures_lite::future::block_on(burn_cpu.adapt(&batch)).unwrap();
            }),
        ),
        (
            "burn, GPU",
            time_ms(reps, || {
                futures_lite::future::block_on(burn_gpu.adapt(&batch)).unwrap();
            }),
        ),
    ];
    println!("GPU: {adapter}");
    println!(
        "adaptation, 1 value + 1 policy step on 256 transitions, Cheetah sizes ({reps} runs):"
    );
    for (name, [med, lo, hi]) in rows {
        println!("  {name:<18} median {med:8.2} ms  (min {lo:.2}, max {hi:.2})");
    }
}
