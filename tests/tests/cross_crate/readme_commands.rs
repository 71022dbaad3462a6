//! The commands the READMEs show still parse: every `cargo run ... -p native ... -- <args>`
//! line of a `sh` block in README.md and native/README.md is parsed by `native`'s own command
//! line, and every `--example NAME` names an example that exists. A renamed flag or
//! subcommand then fails here, not in a newcomer's first hour. (The main job's commands
//! run in `readme_main_job`; the others run in each command's own tests.)
//!
//! Synopses are read in their fullest form: `[--flag V]` as `--flag V`, `a|b` as `a`, and
//! the placeholders `N` (any one capital letter), `NAME` and `0,1,...` as values of their kind.

use std::path::{Path, PathBuf};

use native::cli::Cli;

/// The workspace's root folder.
pub(super) fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The lines of the `sh` code blocks of a Markdown file, with their line numbers.
fn sh_lines(path: &Path) -> Vec<(usize, String)> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    sh_lines_of(&text)
}

/// The lines of the `sh` code blocks of Markdown text, with their line numbers (a line
/// ending in `\` joined with the next).
pub(super) fn sh_lines_of(text: &str) -> Vec<(usize, String)> {
    let mut inside = false;
    let mut out: Vec<(usize, String)> = Vec::new();
    let mut continued = false;
    for (i, line) in text.lines().enumerate() {
        let t = line.trim();
        if t.starts_with("```") {
            inside = !inside && t == "```sh";
            continue;
        }
        if !inside {
            continue;
        }
        // A line ending in `\` goes on on the next one.
        let (body, goes_on) = match t.strip_suffix('\\') {
            Some(b) => (b.trim_end(), true),
            None => (t, false),
        };
        match out.last_mut() {
            Some((_, prev)) if continued => {
                prev.push(' ');
                prev.push_str(body);
            }
            _ => out.push((i + 1, body.to_string())),
        }
        continued = goes_on;
    }
    out
}

/// The part of a shell line that is one `cargo run` command: from `cargo run` to the first
/// `#`, `&&`, `|`, `;` or `>` after it, split on white space.
pub(super) fn cargo_run(line: &str) -> Option<Vec<String>> {
    let start = line.find("cargo run")?;
    let rest = &line[start..];
    let end = [" #", "&&", " | ", ";", " > "]
        .iter()
        .filter_map(|m| rest.find(m))
        .min()
        .unwrap_or(rest.len());
    Some(rest[..end].split_whitespace().map(synopsis_word).collect())
}

/// The arguments after `--` of a `cargo run` command of package `native` (none without
/// `--`), or `None` for another package's command.
pub(super) fn native_args(words: &[String]) -> Option<&[String]> {
    if !words.windows(2).any(|w| w == ["-p", "native"]) {
        return None;
    }
    Some(match words.iter().position(|w| w == "--") {
        Some(i) => &words[i + 1..],
        None => &[],
    })
}

/// A word of a synopsis as a command line would have it.
fn synopsis_word(word: &str) -> String {
    let w = word.trim_matches(|c| c == '[' || c == ']');
    let w = w.split('|').next().unwrap_or(w);
    match w {
        // One capital letter (N, S, J) stands for a number.
        _ if w.len() == 1 && w.chars().all(|c| c.is_ascii_uppercase()) => "2",
        "NAME" => "cheetah-vel",
        "0,1,..." => "0,1",
        other => other,
    }
    .to_string()
}

#[test]
fn the_readmes_commands_parse() {
    let mut native_commands = 0;
    let mut examples = 0;
    for file in ["README.md", "native/README.md"] {
        for (n, line) in sh_lines(&root().join(file)) {
            let Some(words) = cargo_run(&line) else {
                continue;
            };
            let at = format!("{file}:{n}: {line}");
            if let Some(i) = words.iter().position(|w| w == "--example") {
                let name = words
                    .get(i + 1)
                    .unwrap_or_else(|| panic!("{at}: no example name"));
                let package = words
                    .iter()
                    .position(|w| w == "-p")
                    .and_then(|p| words.get(p + 1))
                    .unwrap_or_else(|| panic!("{at}: no -p"));
                let dir = match package.as_str() {
                    "macaw-core" => "core",
                    other => other,
                };
                let example = root().join(dir).join("examples").join(format!("{name}.rs"));
                assert!(
                    example.exists(),
                    "{at}: {} does not exist",
                    example.display()
                );
                examples += 1;
                continue;
            }
            let Some(args) = native_args(&words) else {
                continue;
            };
            // `--help` and `--version` stop clap before the rest is checked: leave them out.
            let args = args
                .iter()
                .filter(|w| !["--help", "-h", "--version"].contains(&w.as_str()));
            let argv = std::iter::once("native".to_string()).chain(args.cloned());
            match Cli::try_from_args(argv) {
                Ok(_) => {}
                // A command of a cargo feature (`--features hdf5`) parses only in a build
                // with it; the test command builds the features in a run of their own.
                Err(e)
                    if words.iter().any(|w| w == "--features")
                        && e.contains("unrecognized subcommand") => {}
                Err(e) => panic!("{at}\ndoes not parse:\n{e}"),
            }
            native_commands += 1;
        }
    }
    // The main job, the usage block and native's own examples: a parser that found none of
    // them would pass without checking anything.
    assert!(
        native_commands >= 15,
        "only {native_commands} native commands found"
    );
    assert!(examples >= 1, "no --example command found");
}
