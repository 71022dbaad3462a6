//! SAC and TD3 learn, their pieces are right: the squashed-Gaussian log-density, Polyak
//! averaging, state save/load.

use burn::tensor::Tensor;
use native::data::collect::DefaultBackend;
use native::rl::agent::{Agent, Minibatch};
use native::rl::nets::{tensor2, to_vec, Mlp};
use native::rl::sac::{squashed_sample, Sac, SacConfig};
use native::rl::td3::{Td3, Td3Config};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

type B = DefaultBackend;
type Inner = burn_flex::Flex;

/// A one-step task: observation x in [-1, 1]^2, reward -(a - x0 / 2)^2 summed over 2 action
/// dimensions, then the episode ends by termination. The best action is a = x0 / 2.
fn bandit_batch(n: usize, rng: &mut ChaCha8Rng) -> Minibatch {
    let mut b = Minibatch {
        len: n,
        ..Default::default()
    };
    for _ in 0..n {
        let x: [f32; 2] = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
        let a: [f32; 2] = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
        let r: f32 = a.iter().map(|ai| -(ai - x[0] / 2.0).powi(2)).sum();
        b.obs.extend(x);
        b.actions.extend(a);
        b.rewards.push(r);
        b.next_obs.extend([0.0, 0.0]);
        b.terminals.push(1.0);
    }
    b
}

fn bandit_return(agent: &dyn Agent, rng: &mut ChaCha8Rng) -> f32 {
    let mut total = 0.0;
    for i in 0..50 {
        let x = [i as f32 / 25.0 - 1.0, 0.3];
        let a = agent.act(&x, false, rng);
        total += a.iter().map(|ai| -(ai - x[0] / 2.0).powi(2)).sum::<f32>();
    }
    total / 50.0
}

#[test]
fn sac_and_td3_learn_a_bandit() {
    let dev = Default::default();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let cfg = SacConfig {
        hidden: vec![32, 32],
        lr: 3e-3,
        ..Default::default()
    };
    let mut sac = Sac::<B>::new(2, 2, cfg, &mut rng, &dev);
    let tcfg = Td3Config {
        hidden: vec![32, 32],
        lr: 3e-3,
        ..Default::default()
    };
    let mut td3 = Td3::<B>::new(2, 2, tcfg, &mut rng, &dev);
    let agents: [&mut dyn Agent; 2] = [&mut sac, &mut td3];
    for agent in agents {
        let before = bandit_return(agent, &mut rng);
        for _ in 0..400 {
            let b = bandit_batch(64, &mut rng);
            agent.update(&b, &mut rng);
        }
        let after = bandit_return(agent, &mut rng);
        assert_eq!(agent.updates(), 400);
        assert!(after > -0.05, "learnt return {after} (before {before})");
        assert!(after > before + 0.02, "improved: {before} -> {after}");
    }
    // SAC's entropy coefficient moved from 1 (tuned towards the target entropy).
    assert!((sac.alpha() - 1.0).abs() > 0.05, "alpha {}", sac.alpha());
}

#[test]
fn squashed_log_density_matches_the_formula() {
    let dev = Default::default();
    let (mean, log_std, eps) = ([0.3f32, -1.2], [-0.5f32, 0.4], [0.7f32, -1.1]);
    let out = tensor2::<Inner>(vec![mean[0], mean[1], log_std[0], log_std[1]], 4, &dev);
    let (a, logp) = squashed_sample(out, tensor2::<Inner>(eps.to_vec(), 2, &dev), 2);
    let (a, logp) = (to_vec(a), to_vec(logp)[0] as f64);
    let mut want = 0.0f64;
    for i in 0..2 {
        let u = f64::from(mean[i]) + f64::from(log_std[i]).exp() * f64::from(eps[i]);
        assert!((f64::from(a[i]) - u.tanh()).abs() < 1e-6);
        let s = f64::from(log_std[i]).exp();
        let gauss = -0.5 * ((u - f64::from(mean[i])) / s).powi(2)
            - s.ln()
            - 0.5 * (2.0 * std::f64::consts::PI).ln();
        want += gauss - (1.0 - u.tanh().powi(2)).ln();
    }
    assert!((logp - want).abs() < 1e-4, "{logp} vs {want}");
    // log std is clamped to [-20, 2].
    let out = tensor2::<Inner>(vec![0.0, 50.0], 2, &dev);
    let (_, lp) = squashed_sample(out, tensor2::<Inner>(vec![0.0], 1, &dev), 1);
    let lp = to_vec(lp)[0] as f64;
    assert!((lp - (-2.0 - 0.5 * (2.0 * std::f64::consts::PI).ln())).abs() < 1e-4);
}

#[test]
fn polyak_mixes_parameters() {
    let dev = Default::default();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let a = Mlp::<Inner>::new(&[3, 4, 1], &mut rng, &dev);
    let b = Mlp::<Inner>::new(&[3, 4, 1], &mut rng, &dev);
    let (pa, pb) = (a.flat_params(), b.flat_params());
    assert_ne!(pa, pb);
    let mixed = a.polyak(&b, 0.25).flat_params();
    for i in 0..pa.len() {
        assert!((mixed[i] - (0.75 * pa[i] + 0.25 * pb[i])).abs() < 1e-6);
    }
    // PyTorch's default init bounds: |w| < 1/sqrt(fan_in).
    assert!(pa[..12].iter().all(|w| w.abs() < 1.0 / 3f32.sqrt()));
    let x = Tensor::<Inner, 2>::zeros([5, 3], &dev);
    assert_eq!(b.forward(x).dims(), [5, 1]);
}

#[test]
fn agent_state_round_trips() {
    let dev = Default::default();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let cfg = SacConfig {
        hidden: vec![8],
        ..Default::default()
    };
    let mut a = Sac::<B>::new(2, 2, cfg.clone(), &mut rng, &dev);
    for _ in 0..5 {
        let b = bandit_batch(8, &mut rng);
        a.update(&b, &mut rng);
    }
    let bytes = a.save().unwrap();
    let mut b = Sac::<B>::new(2, 2, cfg, &mut ChaCha8Rng::seed_from_u64(9), &dev);
    b.load(&bytes).unwrap();
    assert_eq!(b.updates(), 5);
    assert_eq!(a.actor.flat_params(), b.actor.flat_params());
    assert_eq!(a.target.q2.flat_params(), b.target.q2.flat_params());
    // The next update (Adam moments included) is the same on both.
    let batch = bandit_batch(8, &mut rng);
    let s1 = a.update(&batch, &mut ChaCha8Rng::seed_from_u64(0));
    let s2 = b.update(&batch, &mut ChaCha8Rng::seed_from_u64(0));
    assert_eq!(s1, s2);
    assert_eq!(a.actor.flat_params(), b.actor.flat_params());
    // Truncated or foreign state is an error.
    assert!(b.load(&bytes[..bytes.len() - 3]).is_err());
    let td3 = Td3::<B>::new(2, 2, Td3Config::default(), &mut rng, &dev);
    assert!(b.load(&td3.save().unwrap()).is_err());
}
