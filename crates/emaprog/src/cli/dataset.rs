//! `emaprog dataset`: generate, merge, info, verify.

use anyhow::Result;

/// Dataset subcommands.
#[derive(clap::Subcommand, Debug)]
pub enum Dataset {}

/// Runs a dataset subcommand.
pub fn run(dataset: Dataset) -> Result<()> {
    match dataset {}
}
