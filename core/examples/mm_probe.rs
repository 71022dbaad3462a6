use burn::tensor::{Distribution, Tensor};
use burn_flex::Flex;
use std::time::Instant;
fn t(mut f: impl FnMut()) -> f64 {
    f();
    let s = Instant::now();
    for _ in 0..20 {
        f();
    }
    s.elapsed().as_secs_f64() / 20.0 * 1e3
}
fn main() {
    let d = Default::default();
    let (p, c, k) = (10100, 100, 5);
    let g = Tensor::<Flex, 2>::random([k, p], Distribution::Default, &d);
    let z = Tensor::<Flex, 2>::random([k, c], Distribution::Default, &d);
    let gt = Tensor::<Flex, 2>::random([p, k], Distribution::Default, &d);
    let zt = Tensor::<Flex, 2>::random([c, k], Distribution::Default, &d);
    let w = Tensor::<Flex, 2>::random([p, c], Distribution::Default, &d);
    let wt = Tensor::<Flex, 2>::random([c, p], Distribution::Default, &d);
    for _ in 0..2 {
        println!(
            "G^T(view) Z -> [P,c]   {:.3} ms",
            t(|| {
                let _ = g.clone().transpose().matmul(z.clone()).into_data();
            })
        );
        println!(
            "Gt(contig) Z -> [P,c]  {:.3} ms",
            t(|| {
                let _ = gt.clone().matmul(z.clone()).into_data();
            })
        );
        println!(
            "Z^T(view) G -> [c,P]   {:.3} ms",
            t(|| {
                let _ = z.clone().transpose().matmul(g.clone()).into_data();
            })
        );
        println!(
            "Zt(contig) G -> [c,P]  {:.3} ms",
            t(|| {
                let _ = zt.clone().matmul(g.clone()).into_data();
            })
        );
        println!(
            "G W -> [T,c]           {:.3} ms",
            t(|| {
                let _ = g.clone().matmul(w.clone()).into_data();
            })
        );
        println!(
            "G Wt^T(view) -> [T,c]  {:.3} ms",
            t(|| {
                let _ = g.clone().matmul(wt.clone().transpose()).into_data();
            })
        );
        println!(
            "Wt G^T(view) -> [c,T]  {:.3} ms",
            t(|| {
                let _ = wt.clone().matmul(g.clone().transpose()).into_data();
            })
        );
        println!(
            "Z Wt -> [T,P]          {:.3} ms",
            t(|| {
                let _ = z.clone().matmul(wt.clone()).into_data();
            })
        );
        println!(
            "W Z^T(view) -> [P,T]   {:.3} ms",
            t(|| {
                let _ = w.clone().matmul(z.clone().transpose()).into_data();
            })
        );
        println!(
            "add [P,c]              {:.3} ms",
            t(|| {
                let _ = (w.clone() + w.clone()).into_data();
            })
        );
        println!(
            "add [P,c]+[c,P]^T      {:.3} ms",
            t(|| {
                let _ = (w.clone() + wt.clone().transpose()).into_data();
            })
        );
        println!(
            "into_data [P,c]        {:.3} ms",
            t(|| {
                let _ = w.clone().into_data();
            })
        );
    }
}
