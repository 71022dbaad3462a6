//! Upper limits of the sizes the command line accepts, and the checks that enforce them
//! before anything is allocated or started. Every limit is far above what a run of the
//! paper needs; a value beyond it is almost certainly a typo (`--steps 18446744073709551615`,
//! `--batch-size 10000000000`) that would otherwise end in an allocation failure, a panic or
//! a command that never finishes.

use anyhow::{bail, Result};

/// Steps of one recorded episode (`rollout --steps`): 5,000 episodes of 200 steps.
pub const MAX_ROLLOUT_STEPS: usize = 1_000_000;
/// Transitions in one adaptation batch (`eval --batch-size`, the configs' batch sizes).
pub const MAX_BATCH: usize = 1 << 20;
/// Rollouts per task (`eval --rollouts`, `finetune --eval-rollouts`).
pub const MAX_ROLLOUTS: usize = 10_000;
/// Seconds of one benchmark measurement (`bench-envs --seconds`).
pub const MAX_BENCH_SECONDS: f64 = 3_600.0;
/// Rounds of a benchmark (`bench-envs --repeat`).
pub const MAX_BENCH_REPEAT: usize = 100;
/// Threads of a batch (`bench-envs --threads`, `collect --jobs`).
pub const MAX_THREADS: usize = 1_024;
/// Meta-training steps (`meta-train --steps`, `pearl-train --steps`): 100 x the paper's.
pub const MAX_TRAIN_STEPS: u64 = 100_000_000;
/// Classes per few-shot episode (`fewshot --ways`).
pub const MAX_WAYS: usize = 10_000;
/// Support examples per class (`fewshot --shots`).
pub const MAX_SHOTS: usize = 1_000;
/// Episodes per meta-step and per evaluation (`fewshot --meta-batch`, `--eval-episodes`).
pub const MAX_EPISODES: usize = 100_000;
/// Side of an image the few-shot loader decodes (Omniglot's are 105).
pub const MAX_IMAGE_SIDE: u32 = 4_096;

/// `value` must lie in `1..=max`; the error names the flag.
pub fn count(flag: &str, value: u64, max: u64) -> Result<()> {
    if value == 0 {
        bail!("{flag} must be at least 1, got 0");
    }
    if value > max {
        bail!("{flag} is {value}, above the limit of {max}");
    }
    Ok(())
}

/// [`count`] for `usize` values.
pub fn count_usize(flag: &str, value: usize, max: usize) -> Result<()> {
    count(flag, value as u64, max as u64)
}

/// `value` must be finite, positive and at most `max`.
pub fn positive_finite(flag: &str, value: f64, max: f64) -> Result<()> {
    if !value.is_finite() || value <= 0.0 || value > max {
        bail!("{flag} must be a finite number in (0, {max}], got {value}");
    }
    Ok(())
}

/// The widest hidden layer a configuration may ask for.
pub const MAX_WIDTH: usize = 1 << 16;

/// Named checks of configuration numbers; each error says which field and what it must be.
pub mod field {
    /// A learning rate: finite and in (0, 1].
    pub fn lr(name: &str, v: f64) -> Result<(), String> {
        if v.is_finite() && v > 0.0 && v <= 1.0 {
            Ok(())
        } else {
            Err(format!(
                "{name} must be a finite learning rate in (0, 1], got {v}"
            ))
        }
    }

    /// A discount: in (0, 1].
    pub fn gamma(name: &str, v: f64) -> Result<(), String> {
        if v > 0.0 && v <= 1.0 {
            Ok(())
        } else {
            Err(format!("{name} must be in (0, 1], got {v}"))
        }
    }

    /// A fraction such as the Polyak rate tau: in [0, 1].
    pub fn unit(name: &str, v: f64) -> Result<(), String> {
        if (0.0..=1.0).contains(&v) {
            Ok(())
        } else {
            Err(format!("{name} must be in [0, 1], got {v}"))
        }
    }

    /// A weight or scale: finite and at least 0.
    pub fn non_negative(name: &str, v: f64) -> Result<(), String> {
        if v.is_finite() && v >= 0.0 {
            Ok(())
        } else {
            Err(format!("{name} must be finite and at least 0, got {v}"))
        }
    }

    /// A count in `1..=max`.
    pub fn count(name: &str, v: usize, max: usize) -> Result<(), String> {
        if (1..=max).contains(&v) {
            Ok(())
        } else {
            Err(format!("{name} must be in 1..={max}, got {v}"))
        }
    }

    /// Hidden layer widths: at least one layer, each in `1..=MAX_WIDTH`.
    pub fn widths(name: &str, v: &[usize]) -> Result<(), String> {
        if v.is_empty() || v.len() > 64 || v.iter().any(|&w| w == 0 || w > super::MAX_WIDTH) {
            Err(format!(
                "{name} must list 1 to 64 hidden layers of 1..={} units, got {v:?}",
                super::MAX_WIDTH
            ))
        } else {
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_outside_the_limits_are_named_errors() {
        assert!(count("--steps", 1, 10).is_ok());
        assert!(count("--steps", 10, 10).is_ok());
        let zero = count("--steps", 0, 10).unwrap_err().to_string();
        assert!(
            zero.contains("--steps") && zero.contains("at least 1"),
            "{zero}"
        );
        let big = count("--steps", u64::MAX, 10).unwrap_err().to_string();
        assert!(big.contains("above the limit of 10"), "{big}");
        assert!(positive_finite("--seconds", f64::INFINITY, 5.0).is_err());
        assert!(positive_finite("--seconds", f64::NAN, 5.0).is_err());
        assert!(positive_finite("--seconds", 0.0, 5.0).is_err());
        assert!(positive_finite("--seconds", 5.0, 5.0).is_ok());
    }

    #[test]
    fn config_fields_are_checked_by_name() {
        assert!(field::lr("sac.lr", 3e-4).is_ok());
        for bad in [0.0, -1e-3, f64::NAN, f64::INFINITY, 2.0] {
            let e = field::lr("sac.lr", bad).unwrap_err();
            assert!(e.starts_with("sac.lr"), "{e}");
        }
        assert!(field::gamma("gamma", 1.0).is_ok());
        assert!(field::gamma("gamma", 0.0).is_err());
        assert!(field::gamma("gamma", f64::NAN).is_err());
        assert!(field::unit("tau", 0.0).is_ok());
        assert!(field::unit("tau", 1.5).is_err());
        assert!(field::widths("hidden", &[256, 256]).is_ok());
        assert!(field::widths("hidden", &[]).is_err());
        assert!(field::widths("hidden", &[0]).is_err());
        assert!(field::count("batch", 0, 10).is_err());
        assert!(field::non_negative("w", f64::NAN).is_err());
    }
}
