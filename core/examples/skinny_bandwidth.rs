//! How fast the kernels of `host::skinny` make a pass over a W^wt-shaped matrix `[P, 100]`
//! (z W^T and g W for `t` task rows), for sizes from 0.5 MB (in cache) to 32 MB (from
//! memory), on one core or on two at once:
//! `cargo run --release -p macaw-core --example skinny_bandwidth -- [t] [cores]`
//! (t = 1 as in adaptation, 5 as in a meta-step; default 1; cores 1 or 2, default 1). With
//! two cores each makes the same passes over a matrix of its own, and the rate is their sum.
//! Called outside the thread pool, so each pass runs on its calling thread alone.
use macaw_core::host::kernels::Out;
use macaw_core::host::skinny;

fn main() {
    let arg = |i: usize, default: usize, what: &str| {
        std::env::args()
            .nth(i)
            .map_or(default, |s| s.parse().expect(what))
    };
    let t = arg(1, 1, "task rows");
    let cores = arg(2, 1, "cores");
    assert!((1..=5).contains(&t), "t must be 1 to 5");
    assert!((1..=2).contains(&cores), "cores must be 1 or 2");
    let c = 100;
    println!("t = {t} rows, {cores} core(s)");
    for p in [1250usize, 2500, 5000, 10100, 20200, 40400, 80800] {
        let reps = (200_000_000 / (p * c)).max(3);
        let mb = (p * c * 4) as f64 / 1e6;
        for (name, pass) in [("z W^T", 0), ("g W  ", 1)] {
            let run = |seed: usize| {
                let w: Vec<f32> = (0..p * c).map(|i| ((i + seed) % 7) as f32 * 0.01).collect();
                let z: Vec<f32> = (0..t * c).map(|i| (i % 5) as f32 * 0.1).collect();
                let g: Vec<f32> = (0..t * p).map(|i| (i % 3) as f32 * 0.1).collect();
                let (mut zw, mut gw) = (vec![0f32; t * p], vec![0f32; t * c]);
                let t0 = std::time::Instant::now();
                for _ in 0..reps {
                    if pass == 0 {
                        skinny::rows_times_wt(Out::Add(&mut zw), &z, &w, t, p, c);
                    } else {
                        skinny::rows_times_w(Out::Add(&mut gw), &g, &w, t, p, c);
                    }
                }
                std::hint::black_box((&zw, &gw));
                t0.elapsed().as_secs_f64() / reps as f64
            };
            let times: Vec<f64> = std::thread::scope(|s| {
                let handles: Vec<_> = (0..cores).map(|k| s.spawn(move || run(k))).collect();
                handles
                    .into_iter()
                    .map(|h| h.join().expect("a pass"))
                    .collect()
            });
            let slowest = times.iter().cloned().fold(0.0, f64::max);
            println!(
                "{name} P = {p:6} ({mb:5.1} MB): {:8.1} us per pass, {:5.1} GB/s",
                slowest * 1e6,
                cores as f64 * mb / 1e3 / slowest
            );
        }
    }
}
