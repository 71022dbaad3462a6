//! How fast one core makes a pass over a W^wt-shaped matrix `[P, 100]` with the kernels of
//! `fast::skinny` (z W^T and g W for `t` task rows), for sizes from 0.5 MB (in cache) to
//! 32 MB (from memory): `cargo run --release -p macaw-core --example skinny_bandwidth -- [t]`
//! (t = 1 as in adaptation, 5 as in a meta-step; default 1). Called outside the thread pool,
//! so each pass runs on the calling core alone.
use macaw_core::fast::kernels::Out;
use macaw_core::fast::skinny;

fn main() {
    let t: usize = std::env::args()
        .nth(1)
        .map_or(1, |s| s.parse().expect("task rows"));
    assert!((1..=5).contains(&t), "t must be 1 to 5");
    let c = 100;
    println!("t = {t} rows, one core");
    for p in [1250usize, 2500, 5000, 10100, 20200, 40400, 80800] {
        let w: Vec<f32> = (0..p * c).map(|i| (i % 7) as f32 * 0.01).collect();
        let z: Vec<f32> = (0..t * c).map(|i| (i % 5) as f32 * 0.1).collect();
        let g: Vec<f32> = (0..t * p).map(|i| (i % 3) as f32 * 0.1).collect();
        let (mut zw, mut gw) = (vec![0f32; t * p], vec![0f32; t * c]);
        let reps = (200_000_000 / (p * c)).max(3);
        let mb = (p * c * 4) as f64 / 1e6;
        for (name, pass) in [("z W^T", 0), ("g W  ", 1)] {
            let t0 = std::time::Instant::now();
            for _ in 0..reps {
                if pass == 0 {
                    skinny::rows_times_wt(Out::Add(&mut zw), &z, &w, t, p, c);
                } else {
                    skinny::rows_times_w(Out::Add(&mut gw), &g, &w, t, p, c);
                }
            }
            std::hint::black_box((&zw, &gw));
            let s = t0.elapsed().as_secs_f64() / reps as f64;
            println!(
                "{name} P = {p:6} ({mb:5.1} MB): {:8.1} us per pass, {:5.1} GB/s",
                s * 1e6,
                mb / 1e3 / s
            );
        }
    }
}
