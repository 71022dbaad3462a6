//! Values of the command line that are not the commands' own: the `--env` parsers, which
//! give clap the task families as possible values (so `--help` lists them) and report an
//! unknown name with the environment module's own message, and clap's [`ValueEnum`] for
//! the library's enums that flags take ([`Preset`], [`Variant`], [`TrainBackend`],
//! [`Procedure`], [`CollectorEngine`]): their names are those of their serde forms, their
//! help texts their doc comments.

use clap::builder::{PossibleValue, TypedValueParser};
use clap::ValueEnum;

use crate::envs::EnvName;
use crate::rl::host::CollectorEngine;
use crate::train::finetune::Procedure;
use crate::train::{Preset, TrainBackend, Variant};

/// Parser of an `--env` flag that gives an [`EnvName`].
pub fn env_parser() -> EnvParser {
    EnvParser
}

/// Parser of an `--env` flag kept as the family's name (a `String`).
pub fn env_name_parser() -> impl TypedValueParser<Value = String> {
    EnvParser.map(|e: EnvName| e.as_str().to_string())
}

/// The `--env` value parser.
#[derive(Clone, Copy, Debug)]
pub struct EnvParser;

impl TypedValueParser for EnvParser {
    type Value = EnvName;

    fn parse_ref(
        &self,
        _cmd: &clap::Command,
        arg: Option<&clap::Arg>,
        value: &std::ffi::OsStr,
    ) -> Result<EnvName, clap::Error> {
        let flag = arg.map_or("--env".to_string(), |a| a.to_string());
        value.to_string_lossy().parse::<EnvName>().map_err(|e| {
            clap::Error::raw(
                clap::error::ErrorKind::InvalidValue,
                format!("{flag}: {e}\n"),
            )
        })
    }

    fn possible_values(&self) -> Option<Box<dyn Iterator<Item = PossibleValue> + '_>> {
        Some(Box::new(
            EnvName::ALL.iter().map(|e| PossibleValue::new(e.as_str())),
        ))
    }
}

/// Implements [`ValueEnum`] for a library enum: every variant with the name a flag takes and
/// the help text `--help` shows (the variant's doc comment as clap's derive shows one: its
/// lines joined, without the final period).
macro_rules! value_enum {
    ($ty:ident { $($variant:ident => $name:literal, $help:literal;)+ }) => {
        impl ValueEnum for $ty {
            fn value_variants<'a>() -> &'a [Self] {
                &[$($ty::$variant),+]
            }

            fn to_possible_value(&self) -> Option<PossibleValue> {
                Some(match self {
                    $($ty::$variant => PossibleValue::new($name).help($help)),+
                })
            }
        }
    };
}

value_enum!(Preset {
    Default => "default", "Fits this 2-core machine: standard configuration, fewer steps";
    Paper => "paper", "The paper's scale: 1,000,000 steps, checkpoints every 10,000";
    Smoke => "smoke", "A few steps, to check that everything runs";
});

value_enum!(Variant {
    Macaw => "macaw", "MACAW as in the paper";
    MetaBc => "meta-bc", "Meta-behaviour cloning: maximum likelihood in both loops";
    NoWt => "no-wt", "MACAW with plain layers instead of weight transforms";
    NoAdvHead => "no-adv-head", "MACAW without the advantage head";
    FirstOrder => "first-order", "MACAW with the first-order meta-gradient";
    MtFt => "mt-ft", "The multi-task baseline with fine-tuning (MT+FT, the paper's Table 4)";
});

value_enum!(TrainBackend {
    Cpu => "cpu", "The CPU: the host engine of `macaw_core::host` (two threads)";
    Wgpu => "wgpu", "A GPU through burn-wgpu (Vulkan, Metal or DX12): burn's implementation \
        of the meta-step. Needs a build with `--features wgpu`";
});

value_enum!(Procedure {
    Appendix => "appendix", "The paper's appendix D.4: outer-loop learning rates, 100 steps \
        per trajectory after 5 trajectories, offline batch in the pool";
    Authors => "authors", "The authors' code: Adam 1e-5 for both networks, 100 value then \
        200 policy steps per trajectory after 25 rounds of burn-in, only online transitions \
        sampled";
});

value_enum!(CollectorEngine {
    Host => "host", "The host engine: hand-written passes over host memory, both cores on \
        each update";
    Tensor => "tensor", "burn's autodiff on the CPU backend (the reference the host engine \
        is tested against)";
});

#[cfg(test)]
mod tests {
    use super::*;

    /// The name a flag takes.
    fn name<T: ValueEnum>(v: &T) -> String {
        v.to_possible_value()
            .expect("a value")
            .get_name()
            .to_string()
    }

    /// The name in a serialised configuration (config.json, a collection's RunConfig).
    fn serde_name<T: serde::Serialize>(v: &T) -> String {
        serde_json::to_value(v)
            .unwrap()
            .as_str()
            .unwrap()
            .to_string()
    }

    /// A flag's value is spelt as the configuration files spell it.
    #[test]
    fn flag_names_are_the_serialised_names() {
        for v in Preset::value_variants() {
            assert_eq!(name(v), serde_name(v));
        }
        for v in Variant::value_variants() {
            assert_eq!(name(v), serde_name(v));
        }
        for v in Procedure::value_variants() {
            assert_eq!(name(v), serde_name(v));
        }
        for v in CollectorEngine::value_variants() {
            assert_eq!(name(v), serde_name(v));
            assert_eq!(name(v), v.as_str());
        }
        assert_eq!(
            TrainBackend::value_variants()
                .iter()
                .map(name)
                .collect::<Vec<_>>(),
            ["cpu", "wgpu"]
        );
    }

    /// Every variant is listed once and parses back from its name, in any case.
    #[test]
    fn every_variant_parses_back() {
        fn check<T: ValueEnum + PartialEq + std::fmt::Debug>() {
            for v in T::value_variants() {
                assert_eq!(&T::from_str(&name(v), false).unwrap(), v);
                assert_eq!(&T::from_str(&name(v).to_uppercase(), true).unwrap(), v);
                assert_eq!(T::value_variants().iter().filter(|w| *w == v).count(), 1);
            }
        }
        check::<Preset>();
        check::<Variant>();
        check::<TrainBackend>();
        check::<Procedure>();
        check::<CollectorEngine>();
    }
}
