//! The host-engine agents against the tensor-engine (burn autodiff) agents they replace in
//! `collect`: the same initial parameters from the same seed, the same actions, and after a
//! run of updates on the same minibatches the same parameters and losses up to f32 rounding;
//! their state round-trips exactly and bad state is refused with a named error.

use native::data::collect::DefaultBackend;
use native::rl::agent::{Agent, Minibatch};
use native::rl::host::mlp::HostMlp;
use native::rl::host::{HostCritics, HostSac, HostTd3};
use native::rl::nets::Mlp;
use native::rl::sac::{Critics, Sac, SacConfig};
use native::rl::td3::{Td3, Td3Config};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

type B = DefaultBackend;

/// Random transitions of a 5-d observation and 3-d action, some terminal.
fn batch(n: usize, rng: &mut ChaCha8Rng) -> Minibatch {
    let mut u = |k: usize| -> Vec<f32> { (0..k).map(|_| rng.random_range(-1.0..1.0)).collect() };
    let obs = u(n * 5);
    let actions = u(n * 3);
    let rewards = u(n);
    let next_obs = u(n * 5);
    let terminals = u(n)
        .iter()
        .map(|&v| if v > 0.6 { 1.0 } else { 0.0 })
        .collect();
    Minibatch {
        len: n,
        obs,
        actions,
        rewards,
        next_obs,
        terminals,
    }
}

fn flat_host(m: &HostMlp<f32>) -> Vec<f32> {
    m.thetas.concat()
}

fn flat_critics_host(c: &HostCritics) -> Vec<f32> {
    [flat_host(&c.q1), flat_host(&c.q2)].concat()
}

fn flat_critics<Bk: burn::tensor::backend::Backend>(c: &Critics<Bk>) -> Vec<f32> {
    [c.q1.flat_params(), c.q2.flat_params()].concat()
}

fn flat<Bk: burn::tensor::backend::Backend>(m: &Mlp<Bk>) -> Vec<f32> {
    m.flat_params()
}

/// How far the host run's parameters moved from the tensor run's, relative to how far the
/// tensor run moved from the start: ||host - tensor|| / ||tensor - start||.
fn relative_gap(start: &[f32], tensor: &[f32], host: &[f32]) -> f64 {
    let (mut gap, mut moved) = (0.0f64, 0.0f64);
    for ((&s, &t), &h) in start.iter().zip(tensor).zip(host) {
        gap += f64::from(h - t).powi(2);
        moved += f64::from(t - s).powi(2);
    }
    assert!(moved > 0.0, "the updates moved the parameters");
    (gap / moved).sqrt()
}

fn close(a: f32, b: f32, tol: f32) -> bool {
    (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs()))
}

/// The deterministic and the exploring action of one observation, from generators in the
/// same state, agree to f32 rounding.
fn assert_same_actions(tensor: &dyn Agent, host: &dyn Agent) {
    let obs = [0.3, -0.2, 0.9, 0.0, -0.7];
    for explore in [false, true] {
        let a = tensor.act(&obs, explore, &mut ChaCha8Rng::seed_from_u64(4));
        let b = host.act(&obs, explore, &mut ChaCha8Rng::seed_from_u64(4));
        for (x, y) in a.iter().zip(&b) {
            assert!(
                close(*x, *y, 1e-5),
                "act(explore={explore}): {a:?} vs {b:?}"
            );
        }
    }
}

#[test]
fn host_sac_follows_the_tensor_sac() {
    let cfg = SacConfig {
        hidden: vec![64, 64],
        lr: 1e-3,
        ..Default::default()
    };
    let dev = Default::default();
    let mut tensor = Sac::<B>::new(5, 3, cfg.clone(), &mut ChaCha8Rng::seed_from_u64(1), &dev);
    let mut host = HostSac::new(5, 3, cfg, &mut ChaCha8Rng::seed_from_u64(1));
    let start_actor = flat(&tensor.actor);
    let start_critics = flat_critics(&tensor.critics);
    assert_eq!(start_actor, flat_host(&host.actor), "same initial actor");
    assert_eq!(
        start_critics,
        flat_critics_host(&host.critics),
        "same initial critics"
    );

    assert_same_actions(&tensor, &host);

    // 96 rows: the host engine splits them into two halves.
    let mut data = ChaCha8Rng::seed_from_u64(2);
    for k in 0..6 {
        let b = batch(96, &mut data);
        let st = tensor.update(&b, &mut ChaCha8Rng::seed_from_u64(10 + k));
        let sh = host.update(&b, &mut ChaCha8Rng::seed_from_u64(10 + k));
        assert!(
            close(st.critic_loss, sh.critic_loss, 1e-4),
            "update {k}: {st:?} vs {sh:?}"
        );
        assert!(
            close(st.actor_loss.unwrap(), sh.actor_loss.unwrap(), 1e-4),
            "update {k}: {st:?} vs {sh:?}"
        );
        assert!(
            close(st.alpha, sh.alpha, 1e-5),
            "update {k}: {st:?} vs {sh:?}"
        );
    }
    assert_eq!(host.updates(), 6);
    assert!(close(tensor.alpha(), host.alpha(), 1e-5));
    let actor_gap = relative_gap(&start_actor, &flat(&tensor.actor), &flat_host(&host.actor));
    let critic_gap = relative_gap(
        &start_critics,
        &flat_critics(&tensor.critics),
        &flat_critics_host(&host.critics),
    );
    let target_gap = relative_gap(
        &start_critics,
        &flat_critics(&tensor.target),
        &flat_critics_host(&host.target),
    );
    assert!(actor_gap < 1e-3, "actor gap {actor_gap}");
    assert!(critic_gap < 1e-3, "critic gap {critic_gap}");
    assert!(target_gap < 1e-3, "target gap {target_gap}");
}

#[test]
fn host_td3_follows_the_tensor_td3() {
    let cfg = Td3Config {
        hidden: vec![64, 64],
        lr: 1e-3,
        ..Default::default()
    };
    let dev = Default::default();
    let mut tensor = Td3::<B>::new(5, 3, cfg.clone(), &mut ChaCha8Rng::seed_from_u64(1), &dev);
    let mut host = HostTd3::new(5, 3, cfg, &mut ChaCha8Rng::seed_from_u64(1));
    let start_actor = flat(&tensor.actor);
    let start_critics = flat_critics(&tensor.critics);
    assert_eq!(start_actor, flat_host(&host.actor));
    assert_eq!(start_critics, flat_critics_host(&host.critics));

    assert_same_actions(&tensor, &host);

    let mut data = ChaCha8Rng::seed_from_u64(2);
    for k in 0..6 {
        let b = batch(96, &mut data);
        let st = tensor.update(&b, &mut ChaCha8Rng::seed_from_u64(10 + k));
        let sh = host.update(&b, &mut ChaCha8Rng::seed_from_u64(10 + k));
        assert!(
            close(st.critic_loss, sh.critic_loss, 1e-4),
            "update {k}: {st:?} vs {sh:?}"
        );
        assert_eq!(
            st.actor_loss.is_some(),
            sh.actor_loss.is_some(),
            "delayed actor steps"
        );
        if let (Some(a), Some(b)) = (st.actor_loss, sh.actor_loss) {
            assert!(close(a, b, 1e-4), "update {k}: {st:?} vs {sh:?}");
        }
    }
    let gaps = [
        relative_gap(&start_actor, &flat(&tensor.actor), &flat_host(&host.actor)),
        relative_gap(
            &start_critics,
            &flat_critics(&tensor.critics),
            &flat_critics_host(&host.critics),
        ),
        relative_gap(
            &start_actor,
            &flat(&tensor.target_actor),
            &flat_host(&host.target_actor),
        ),
        relative_gap(
            &start_critics,
            &flat_critics(&tensor.target_critics),
            &flat_critics_host(&host.target_critics),
        ),
    ];
    for (what, g) in ["actor", "critics", "target actor", "target critics"]
        .iter()
        .zip(gaps)
    {
        assert!(g < 1e-3, "{what} gap {g}");
    }
}

/// A wrong gradient shows: the same comparison with a different minibatch for the host
/// agent is far outside the tolerance above (so the test above can fail).
#[test]
fn the_gap_measure_separates_different_updates() {
    let cfg = SacConfig {
        hidden: vec![64, 64],
        lr: 1e-3,
        ..Default::default()
    };
    let dev = Default::default();
    let mut tensor = Sac::<B>::new(5, 3, cfg.clone(), &mut ChaCha8Rng::seed_from_u64(1), &dev);
    let mut host = HostSac::new(5, 3, cfg, &mut ChaCha8Rng::seed_from_u64(1));
    let start = flat(&tensor.actor);
    let (mut d1, mut d2) = (ChaCha8Rng::seed_from_u64(2), ChaCha8Rng::seed_from_u64(3));
    for k in 0..6 {
        tensor.update(&batch(96, &mut d1), &mut ChaCha8Rng::seed_from_u64(10 + k));
        host.update(&batch(96, &mut d2), &mut ChaCha8Rng::seed_from_u64(10 + k));
    }
    let gap = relative_gap(&start, &flat(&tensor.actor), &flat_host(&host.actor));
    assert!(gap > 0.1, "gap {gap}");
}

#[test]
fn host_agent_state_round_trips_and_bad_state_is_refused() {
    let cfg = SacConfig {
        hidden: vec![16],
        ..Default::default()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut a = HostSac::new(5, 3, cfg.clone(), &mut rng);
    let mut data = ChaCha8Rng::seed_from_u64(6);
    for _ in 0..3 {
        a.update(&batch(80, &mut data), &mut rng);
    }
    let bytes = a.save().unwrap();
    let mut b = HostSac::new(5, 3, cfg.clone(), &mut ChaCha8Rng::seed_from_u64(9));
    b.load(&bytes).unwrap();
    assert_eq!(b.updates(), 3);
    let next = batch(80, &mut data);
    let s1 = a.update(&next, &mut ChaCha8Rng::seed_from_u64(0));
    let s2 = b.update(&next, &mut ChaCha8Rng::seed_from_u64(0));
    assert_eq!(
        s1, s2,
        "the next update is the same (Adam moments included)"
    );
    assert_eq!(a.save().unwrap(), b.save().unwrap());

    let mut fresh = HostSac::new(5, 3, cfg.clone(), &mut ChaCha8Rng::seed_from_u64(9));
    let before = fresh.save().unwrap();
    let err = fresh
        .load(&bytes[..bytes.len() - 3])
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("truncated") || err.contains("corrupt"),
        "{err}"
    );
    // A TD3 state, a tensor-engine state, another size, a NaN: each refused by name.
    let td3 = HostTd3::new(5, 3, Td3Config::default(), &mut rng);
    let err = fresh.load(&td3.save().unwrap()).unwrap_err().to_string();
    assert!(err.contains("host-engine SAC"), "{err}");
    let tensor = Sac::<B>::new(5, 3, cfg.clone(), &mut rng, &Default::default());
    let err = fresh.load(&tensor.save().unwrap()).unwrap_err().to_string();
    assert!(err.contains("--engine tensor"), "{err}");
    let wider = HostSac::new(
        5,
        3,
        SacConfig {
            hidden: vec![17],
            ..cfg
        },
        &mut rng,
    );
    let err = fresh.load(&wider.save().unwrap()).unwrap_err().to_string();
    assert!(
        err.contains("SAC actor") && err.contains("expected"),
        "{err}"
    );
    let mut nan = bytes.clone();
    // The actor's first weight sits after the format, scalars and section headers; find it
    // by its bytes.
    let first = a_first_weight(&bytes);
    nan[first..first + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    let err = fresh.load(&nan).unwrap_err().to_string();
    assert!(err.contains("NaN"), "{err}");
    assert_eq!(
        fresh.save().unwrap(),
        before,
        "a refused state changes nothing"
    );
}

/// Byte offset of the first tensor value in a host SAC state (section 2 of the pack).
fn a_first_weight(bytes: &[u8]) -> usize {
    let u64_at = |p: usize| u64::from_le_bytes(bytes[p..p + 8].try_into().unwrap()) as usize;
    let mut pos = 8;
    for _ in 0..2 {
        let len = u64_at(pos);
        pos += 8 + len;
    }
    pos + 8
}
