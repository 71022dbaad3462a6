//! The `native` command line. Run `cargo run -p native -- --help`. The commands are in the
//! command layer `native::cli`; here they are parsed and run, and an error is printed.

use std::process::ExitCode;

/// Parses the command line (exit status 2 when it does not parse), runs its command and
/// exits with status 0, or 1 after printing the error on one line of stderr.
fn main() -> ExitCode {
    match native::cli::run(native::cli::Cli::from_env()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", one_line(&e));
            ExitCode::FAILURE
        }
    }
}

/// The error and its causes, joined by `: `.
fn one_line(e: &anyhow::Error) -> String {
    let mut chain = e.chain();
    let mut message = chain.next().map(ToString::to_string).unwrap_or_default();
    for cause in chain {
        // An error whose message already ends with its cause's (thiserror's
        // "{path}: {source}") is not told the cause twice.
        let cause_text = cause.to_string();
        if !message.ends_with(&cause_text) {
            message += &format!(": {cause_text}");
        }
    }
    message
}
