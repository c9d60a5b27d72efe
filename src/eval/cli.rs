use anyhow::{Result, bail};
#[derive(clap::Args)]
pub struct EvalArgs {}
#[derive(clap::Args)]
pub struct EvalVosArgs {}
pub fn run_eval(_a: EvalArgs) -> Result<()> {
    bail!("not yet implemented")
}
pub fn run_eval_vos(_a: EvalVosArgs) -> Result<()> {
    bail!("not yet implemented")
}
