//! `showtell synth`.

use std::path::PathBuf;

use anyhow::Result;

use super::{DemoConfig, FrameFormat, Preset, TestConfig};

/// Generate a synthetic demonstration video with exact ground truth, or (`--test-of`) hand-free
/// test scenes of a demonstration's objects, or (`--workspace-of`) the same kind of scenes
/// without them.
#[derive(clap::Args, Debug)]
pub struct SynthArgs {
    /// Output directory (replaced atomically).
    #[arg(long)]
    pub out: PathBuf,
    /// Seed of every random choice; the same seed gives byte-identical output. Default 0; with
    /// --test-of or --workspace-of, derived from the demonstration's seed.
    #[arg(long)]
    pub seed: Option<u64>,
    #[arg(long, value_enum, default_value_t = Preset::Sort, conflicts_with = "test_of")]
    pub preset: Preset,
    /// Frame width [default: 640, or the demonstration's with --test-of].
    #[arg(long)]
    pub width: Option<u32>,
    /// Frame height [default: 480, or the demonstration's with --test-of].
    #[arg(long)]
    pub height: Option<u32>,
    /// Frames per second [default: 10, or the demonstration's with --test-of].
    #[arg(long)]
    pub fps: Option<f64>,
    /// Length of the demonstration.
    #[arg(long, default_value_t = 15.0, conflicts_with = "test_of")]
    pub seconds: f64,
    /// Novel objects (manipulated and untouched), 1..=8 [default: per preset].
    #[arg(long, conflicts_with = "test_of")]
    pub objects: Option<usize>,
    #[arg(long, value_enum, default_value_t = FrameFormat::Mp4)]
    pub format: FrameFormat,
    /// Make test scenes for the demonstration in this directory instead.
    #[arg(long, conflicts_with = "workspace_of")]
    pub test_of: Option<PathBuf>,
    /// Make workspace scenes for the demonstration in this directory instead: test-scene-like
    /// clips (tables, distractors, trays, a panning camera) with none of its objects, whose
    /// frames `showtell train --negatives` takes as background. Their seeds never repeat a
    /// test scene's.
    #[arg(long, conflicts_with_all = ["preset", "seconds", "objects"])]
    pub workspace_of: Option<PathBuf>,
    /// Number of test (or workspace) scenes.
    #[arg(long, default_value_t = 5)]
    pub count: usize,
    /// Frames per test (or workspace) scene.
    #[arg(long, default_value_t = 24)]
    pub frames: usize,
    /// Also write a contact sheet PNG (12 frames with ground-truth overlays); with --test-of,
    /// a directory that gets one sheet per scene.
    #[arg(long)]
    pub sheet: Option<PathBuf>,
}

pub fn run(a: SynthArgs) -> Result<()> {
    let workspace = a.workspace_of.is_some();
    if let Some(demo) = a.test_of.or(a.workspace_of) {
        let cfg = TestConfig {
            demo,
            count: a.count,
            seed: a.seed,
            frames: a.frames,
            format: a.format,
            width: a.width,
            height: a.height,
            fps: a.fps,
            sheets: a.sheet.clone(),
            workspace,
        };
        let set = super::write_test_set(&cfg, &a.out)?;
        println!(
            "wrote {} {} scenes of {} frames to {}",
            set.scenes.len(),
            if workspace { "workspace" } else { "test" },
            cfg.frames,
            a.out.display()
        );
        return Ok(());
    }
    let cfg = DemoConfig {
        seed: a.seed.unwrap_or(0),
        preset: a.preset,
        width: a.width.unwrap_or(640),
        height: a.height.unwrap_or(480),
        fps: a.fps.unwrap_or(10.0),
        seconds: a.seconds,
        objects: a.objects,
        format: a.format,
        effects: true,
    };
    let gt = super::write_demo(&cfg, &a.out, a.sheet.as_deref())?;
    println!(
        "wrote {} frames ({}x{}, {} fps, preset {}) with {} objects and {} grasps to {}",
        gt.frame_count,
        gt.width,
        gt.height,
        gt.fps,
        gt.preset,
        gt.objects.len(),
        gt.grasps.len(),
        a.out.display()
    );
    Ok(())
}
