//! `showtell demo`.
use anyhow::{Result, bail};
#[derive(clap::Args)]
pub struct DemoArgs {}
pub fn run(_a: DemoArgs) -> Result<()> {
    bail!("not yet implemented")
}
