//! The regression targets of PEARL's SAC learner (Rakelly et al., 2019, as in their code: a
//! state-value function V with a target copy, twin Q, entropy weight 1 with the rewards
//! scaled instead). Everything here is without gradient.

use burn::tensor::backend::Backend;
use burn::tensor::Tensor;

/// Target of both Q functions: `reward_scale r + gamma (1 - terminal) V'(s', z)`, with the
/// target copy V' of the value function; all `[n, 1]`.
pub fn q_target<B: Backend>(
    rewards: Tensor<B, 2>,
    terminals: Tensor<B, 2>,
    target_v_next: Tensor<B, 2>,
    reward_scale: f64,
    gamma: f64,
) -> Tensor<B, 2> {
    let not_done = terminals.neg().add_scalar(1.0);
    (rewards.mul_scalar(reward_scale) + not_done * target_v_next.mul_scalar(gamma)).detach()
}

/// Target of V: `min(Q1, Q2)(s, a, z) - log pi(a | s, z)` for a fresh action a of the policy;
/// all `[n, 1]`.
pub fn v_target<B: Backend>(
    q1: Tensor<B, 2>,
    q2: Tensor<B, 2>,
    log_pi: Tensor<B, 2>,
) -> Tensor<B, 2> {
    (q1.min_pair(q2) - log_pi).detach()
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;
    use macaw_core::Cpu;

    fn col(v: &[f32]) -> Tensor<Cpu, 2> {
        Tensor::from_data(
            TensorData::new(v.to_vec(), [v.len(), 1]),
            &Default::default(),
        )
    }

    fn host(t: Tensor<Cpu, 2>) -> Vec<f32> {
        t.into_data().to_vec::<f32>().unwrap()
    }

    #[test]
    fn q_target_by_hand() {
        // r = (1, -2, 0.5), terminal = (0, 1, 0), V'(s') = (10, 7, -4), scale 5, gamma 0.9:
        // 5 + 9 = 14; -10 + 0 = -10; 2.5 - 3.6 = -1.1.
        let y = q_target(
            col(&[1.0, -2.0, 0.5]),
            col(&[0.0, 1.0, 0.0]),
            col(&[10.0, 7.0, -4.0]),
            5.0,
            0.9,
        );
        for (got, want) in host(y).iter().zip([14.0, -10.0, -1.1]) {
            assert!((got - want).abs() < 1e-5, "{got} vs {want}");
        }
    }

    #[test]
    fn v_target_by_hand() {
        // min(3, 2) - (-0.5) = 2.5; min(-1, 4) - 1 = -2.
        let y = v_target(col(&[3.0, -1.0]), col(&[2.0, 4.0]), col(&[-0.5, 1.0]));
        assert_eq!(host(y), vec![2.5, -2.0]);
    }
}
