use anyhow::Result;
use clap::{Parser, Subcommand};

/// mimalloc, not glibc's malloc: training's peak RSS with glibc varied from 1.27 to 1.58 GB
/// between runs of the same work (per-thread arenas keep freed tensors' pages) and went over
/// issue 6's 1.5 GB; with mimalloc it was 0.73 GB in both runs measured, with the same model.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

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
    /// Salient Objects Dataset Creation, stage by stage.
    Sodc(Box<showtell::sodc::cli::SodcArgs>),
    /// Inspect an MP4/MOV or frame folder, or extract its frames.
    Video(showtell::video::cli::VideoArgs),
    /// Train the manipulated-objects detector on a COCO dataset.
    Train(showtell::detector::cli::TrainArgs),
    /// Run a trained detector on an image, a frame folder or a COCO dataset's images.
    Detect(showtell::detector::cli::DetectArgs),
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
        Command::Sodc(a) => showtell::sodc::cli::run(*a),
        Command::Train(a) => showtell::detector::cli::run_train(a),
        Command::Detect(a) => showtell::detector::cli::run_detect(a),
    }
}
