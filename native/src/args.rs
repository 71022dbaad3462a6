//! Shared pieces of the command-line arguments: the `--env` parsers, which give clap the
//! task families as possible values (so `--help` lists them) and report an unknown name
//! with the environment module's own message.

use clap::builder::{PossibleValue, TypedValueParser};

use crate::envs::EnvName;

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
