//! The synthetic quick start: `cargo run --release -p macaw-core --example quick_start`.
use macaw_core::synthetic::QuickStart;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    macaw_core::tune_allocator();
    let mut qs = QuickStart::default();
    if let Some(steps) = std::env::args().nth(1) {
        qs.meta_steps = steps.parse()?;
        qs.multitask_steps = qs.meta_steps;
    }
    let t0 = std::time::Instant::now();
    let report = qs.run(|r| {
        if r.step % 100 == 0 {
            eprintln!(
                "step {:5}  value inner {:.3} outer {:.3}  policy inner {:.3} outer {:.3}",
                r.step, r.value_inner, r.value_outer, r.policy_inner, r.policy_outer
            );
        }
    })?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    eprintln!("took {:.1}s", t0.elapsed().as_secs_f64());
    Ok(())
}
