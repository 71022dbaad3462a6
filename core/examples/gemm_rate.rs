//! The `gemm` crate's f32 rate at the shapes of Offline PEARL's step (5 tasks x 256 rows,
//! 3 x 300 hidden), on one core and on two at once, and from it the fastest a step that does
//! `--macs` G multiply-adds could be:
//! `cargo run --release -p macaw-core --example gemm_rate -- [--macs 4.43] [--reps 200]`.
//!
//! Shapes (m x k times k x n): the forward product of a hidden layer (1280 x 300 x 300), its
//! weight gradient (300 x 1280 x 300: the contraction over the rows) and the first layer's
//! forward (1280 x 31 x 300). Two cores run as the host engine shares a product: each does
//! half of the rows (of the output for the weight gradient) on its own thread.
use std::time::Instant;

fn product(dst: &mut [f32], lhs: &[f32], rhs: &[f32], (m, k, n): (usize, usize, usize)) {
    // Row-major lhs [m, k], rhs [k, n], dst [m, n].
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            false,
            lhs.as_ptr(),
            1,
            k as isize,
            rhs.as_ptr(),
            1,
            n as isize,
            0.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// G multiply-adds per second of `reps` products of shape `(m, k, n)` on `cores` threads.
fn rate((m, k, n): (usize, usize, usize), cores: usize, reps: usize) -> f64 {
    let part = m.div_ceil(cores);
    let lhs: Vec<f32> = (0..m * k).map(|i| (i % 7) as f32 * 0.01).collect();
    let rhs: Vec<f32> = (0..k * n).map(|i| (i % 5) as f32 * 0.01).collect();
    let mut dst = vec![0f32; m * n];
    let t0 = Instant::now();
    std::thread::scope(|s| {
        for (rows, out) in lhs.chunks(part * k).zip(dst.chunks_mut(part * n)) {
            let rhs = &rhs;
            s.spawn(move || {
                let rm = rows.len() / k;
                for _ in 0..reps {
                    product(out, rows, rhs, (rm, k, n));
                }
            });
        }
    });
    std::hint::black_box(&dst);
    (m * k * n * reps) as f64 / t0.elapsed().as_secs_f64() / 1e9
}

fn main() {
    let mut macs = 4.43;
    let mut reps = 200;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let v = args.next().unwrap_or_default();
        match a.as_str() {
            "--macs" => macs = v.parse().unwrap_or(macs),
            "--reps" => reps = v.parse().unwrap_or(reps),
            _ => {
                eprintln!("usage: gemm_rate [--macs G] [--reps N]");
                std::process::exit(2);
            }
        }
    }
    println!("shape (m x k x n)      1 core GMAC/s   2 cores GMAC/s");
    let mut best2 = 0f64;
    for shape in [(1280, 300, 300), (300, 1280, 300), (1280, 31, 300)] {
        let r1 = rate(shape, 1, reps);
        let r2 = rate(shape, 2, reps);
        best2 = best2.max(r2);
        println!(
            "{:>4} x {:>4} x {:>4}     {r1:>12.1}   {r2:>14.1}",
            shape.0, shape.1, shape.2
        );
    }
    println!(
        "a step of {macs} G multiply-adds at the best two-core rate ({best2:.1} G/s): {:.1} ms",
        macs / best2 * 1e3
    );
}
