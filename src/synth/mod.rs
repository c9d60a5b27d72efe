//! Synthetic demonstrations with exact ground truth, honestly labelled as synthetic.
//!
//! `showtell synth` renders a table scene with construction-kit objects, trays and distractors,
//! and a person's arm and hand that picks objects up, turns them in front of the camera and puts
//! them down ([`presets`]); `--test-of` renders hand-free test clips of the same objects
//! ([`testscene`]). Ground truth ([`gt`]) comes from the renderer's id buffer, so masks are exact.
//!
//! Frames are composited from sprites rendered once per object view ([`model`], [`design`]),
//! the hand is drawn from signed-distance shapes ([`hand`]), and the MP4 is written with
//! [`crate::video::encode`].

pub mod cli;
pub mod clip;
pub mod design;
pub mod gt;
pub mod hand;
pub mod model;
pub mod noise;
pub mod overlay;
pub mod presets;
pub mod raster;
pub mod render;
pub mod rng;
pub mod scene;
pub mod script;
pub mod testscene;
pub mod texture;

use std::path::Path;

use anyhow::Result;

pub use clip::{Clip, FrameFormat};
pub use gt::GroundTruth;
pub use presets::{DemoConfig, Preset};
pub use testscene::{TestConfig, write_test_set};

/// Render the demonstration `cfg` into the directory `out` (replaced atomically).
/// With `sheet`, also writes a contact sheet PNG with ground-truth overlays there.
pub fn write_demo(cfg: &DemoConfig, out: &Path, sheet: Option<&Path>) -> Result<GroundTruth> {
    let mut clip = presets::plan(cfg)?;
    let staged = crate::util::StagedDir::new(out)?;
    let gt = clip.write(staged.path(), cfg.format, "synth", sheet)?;
    staged.commit()?;
    Ok(gt)
}
