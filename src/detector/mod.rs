//! The manipulated-objects detector (MOD): a Faster R-CNN head trained in candle on a frozen
//! EfficientNet-Lite0 run by tract.
//!
//! Training ([`train::train`]) caches backbone features, trains neck + RPN + RoI head with Adam
//! and writes a model directory ([`store`]); [`Detector`] loads it once and serves
//! `detect(&Frame)` from any thread:
//!
//! ```no_run
//! # use std::sync::Arc;
//! # use showtell::detector::{Detector, EffNetBackbone};
//! # fn main() -> anyhow::Result<()> {
//! let backbone = Arc::new(EffNetBackbone::load(None)?);
//! let det = Detector::load("model".as_ref(), backbone)?;
//! # let frame: showtell::primitives::Frame = unimplemented!();
//! for d in det.detect(&frame)? {
//!     println!("{} ({}) {:.2} {:?}", d.label, d.class, d.score, d.bbox);
//! }
//! # Ok(()) }
//! ```
//!
//! The backbone ([`crate::models::Backbone`] behind [`EffNetBackbone`]) is seen through
//! [`FeatureExtractor`]; the model records the ONNX's SHA-256 and refuses other weights.

pub mod anchors;
pub mod augment;
pub mod backbone;
pub mod boxes;
pub mod cli;
pub mod const_matmul;
pub mod data;
pub mod im2col;
pub mod infer;
pub mod model;
pub mod paste;
pub mod roi_align;
pub mod store;
pub mod targets;
pub mod train;

use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result};
use image::RgbImage;
use serde::{Deserialize, Serialize};

pub use backbone::{BackboneInfo, EffNetBackbone, FeatureExtractor, FeatureMap, FeatureMaps};
pub use data::{ClassInfo, Dataset};
pub use infer::{InferParams, StageTimes};
pub use store::Manifest;
pub use train::{TrainOptions, TrainReport};

use crate::primitives::{BBox, Frame};
use infer::{AnchorCache, detect_input};
use model::{Head, NeckInput};

/// One detected object.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Detection {
    /// Detector class index: 0 is the first grasped object.
    pub class: usize,
    /// The training dataset's COCO category id of that class.
    pub category_id: i64,
    pub label: String,
    pub score: f32,
    pub bbox: BBox,
}

/// A trained detector, loaded once; `Send + Sync`, so one instance can serve many threads.
pub struct Detector {
    head: Head,
    manifest: Manifest,
    backbone: Arc<dyn FeatureExtractor>,
    anchors: AnchorCache,
    pub params: InferParams,
}

impl Detector {
    /// Load and verify the model directory (see [`store::load`]) for `backbone`.
    pub fn load(dir: &Path, backbone: Arc<dyn FeatureExtractor>) -> Result<Self> {
        let loaded = store::load(dir, Some(backbone.info()))?;
        let params = InferParams::from_head(&loaded.head);
        Ok(Self {
            head: loaded.head,
            manifest: loaded.manifest,
            backbone,
            anchors: AnchorCache::default(),
            params,
        })
    }

    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    pub fn classes(&self) -> &[ClassInfo] {
        &self.manifest.classes
    }

    pub fn detect(&self, frame: &Frame) -> Result<Vec<Detection>> {
        Ok(self.detect_timed(&frame.image)?.0)
    }

    /// Detections and the time spent in each stage.
    pub fn detect_timed(&self, img: &RgbImage) -> Result<(Vec<Detection>, StageTimes)> {
        let mut times = StageTimes::default();
        let t0 = Instant::now();
        let config = &self.head.config;
        let seen = config.backbone_input(img);
        let (w, h) = seen.dimensions();
        let (sx, sy) = (
            img.width() as f32 / w as f32,
            img.height() as f32 / h as f32,
        );
        let features = self
            .backbone
            .extract(&seen, config.use_c5)
            .context("running the backbone")?;
        features.validate(self.backbone.info())?;
        let input = NeckInput::from_features(&features)?;
        times.backbone = t0.elapsed();
        let raw = detect_input(&self.head, &self.anchors, &input, &self.params, &mut times)?;
        let dets = raw
            .into_iter()
            .map(|d| {
                let c = &self.manifest.classes[d.class];
                Detection {
                    class: d.class,
                    category_id: c.id,
                    label: c.name.clone(),
                    score: d.score,
                    bbox: d
                        .bbox
                        .scale(sx, sy)
                        .clamp(img.width() as f32, img.height() as f32),
                }
            })
            .collect();
        Ok((dets, times))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detector_is_send_and_sync() {
        fn check<T: Send + Sync>() {}
        check::<Detector>();
    }
}
