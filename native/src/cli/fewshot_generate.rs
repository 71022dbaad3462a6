//! `native fewshot-generate`: the generated glyph set of `macaw_core::fewshot` in
//! Omniglot's folder layout (a substitute, not Omniglot).

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use crate::fewshot::{write_omniglot_layout, OMNIGLOT_SIDE};
use crate::limits;

/// Arguments of `native fewshot-generate`.
#[derive(Args, Debug, Clone)]
pub struct FewshotGenerateArgs {
    /// Output folder (gets images_background/ and images_evaluation/).
    #[arg(long)]
    pub out: PathBuf,
    /// Write into images_background/ and images_evaluation/ even if they exist.
    #[arg(long)]
    pub force: bool,
    /// Characters (1,623 like Omniglot).
    #[arg(long, default_value_t = 1623)]
    pub characters: usize,
    /// Drawings per character.
    #[arg(long, default_value_t = 20)]
    pub drawings: usize,
    /// Seed of the generated glyphs.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// `native fewshot-generate`.
pub fn run(a: &FewshotGenerateArgs) -> Result<()> {
    crate::output::check_fresh(
        ["images_background", "images_evaluation"].map(|d| a.out.join(d)),
        a.force,
    )?;
    limits::count_usize("--characters", a.characters, 100_000)?;
    limits::count_usize("--drawings", a.drawings, 1_000)?;
    let set = macaw_core::fewshot::GlyphSet::generated_at(
        a.characters,
        a.drawings,
        a.seed,
        OMNIGLOT_SIDE,
    );
    let background = a.characters * 964 / 1623;
    write_omniglot_layout(&set, OMNIGLOT_SIDE, &a.out, background)?;
    Ok(())
}
