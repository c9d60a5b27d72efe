use anyhow::{Result, bail};
#[derive(clap::Args)]
pub struct SynthArgs {}
pub fn run(_a: SynthArgs) -> Result<()> {
    bail!("not yet implemented")
}
