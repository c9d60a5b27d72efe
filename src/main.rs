use anyhow::Result;
use clap::{Args, Parser, Subcommand};

/// Learn to detect novel objects by watching one demonstration video, on the robot's CPU.
#[derive(Parser)]
#[command(name = "showtell", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the whole pipeline on a built-in demonstration and write an HTML report.
    Demo(showtell::demo::DemoArgs),
    /// Generate a synthetic demonstration (or test scenes) with exact ground truth.
    Synth(showtell::synth::cli::SynthArgs),
    /// COCO detection metrics (pycocotools-identical) plus P/R/F1 over IoU .5:.95.
    Eval(showtell::eval::cli::EvalArgs),
    /// DAVIS video-object-segmentation J and F for mask sequences.
    EvalVos(showtell::eval::cli::EvalVosArgs),
    /// Pretrained models: fetch, check, bundle for an offline robot, list.
    Models(showtell::models::cli::ModelsArgs),
    /// Inspect an MP4/MOV or frame folder, or extract its frames.
    Video(showtell::video::cli::VideoArgs),
    /// Salient Objects Dataset Creation, step by step.
    Sodc(SodcArgs),
}

#[derive(Args)]
struct SodcArgs {
    #[command(subcommand)]
    command: SodcCommand,
}

#[derive(Subcommand)]
enum SodcCommand {
    /// Step 1: per frame, masks of the objects the hands hold (grasp seeds).
    Seed(showtell::sodc::seed::cli::SeedArgs),
    /// Score a seed set against synthetic ground truth or a hand-checked box annotation.
    SeedEval(showtell::sodc::seed::cli::SeedEvalArgs),
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("SHOWTELL_LOG")
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    match cli.command {
        Command::Demo(a) => showtell::demo::run(a),
        Command::Synth(a) => showtell::synth::cli::run(a),
        Command::Eval(a) => showtell::eval::cli::run_eval(a),
        Command::EvalVos(a) => showtell::eval::cli::run_eval_vos(a),
        Command::Models(a) => showtell::models::cli::run(a),
        Command::Video(a) => showtell::video::cli::run(a),
        Command::Sodc(a) => match a.command {
            SodcCommand::Seed(a) => showtell::sodc::seed::cli::run_seed(a),
            SodcCommand::SeedEval(a) => showtell::sodc::seed::cli::run_seed_eval(a),
        },
    }
}
