//! showtell: learn to detect novel objects by watching one demonstration video.
//!
//! Data flows one way through the stage modules:
//! `video` → `sodc` (seeds → tracks → clusters → dataset) → `detector` → serving.
//! `synth` makes demonstrations with exact ground truth, `eval` measures every stage, and
//! `primitives` holds the small typed values they exchange.

pub mod coco;
pub mod demo;
pub mod detector;
pub mod eval;
pub mod models;
pub mod primitives;
pub mod report;
pub mod sodc;
pub mod synth;
pub mod util;
pub mod video;
