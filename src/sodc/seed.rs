//! Grasp seeds: the boundary between step 1 (what the hands hold, frame by frame) and step 2
//! (tracking each seed through the whole video).

use std::path::Path;

use anyhow::{Context, Result, ensure};
use serde::{Deserialize, Serialize};

use super::track::{HandBox, VideoRef};
use crate::primitives::{BBox, CocoRle, Side};

pub const SEEDSET_FORMAT: &str = "showtell-seeds/1";

/// One grasped-object mask in one frame. Frames are independent: no seed knows about another.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Seed {
    pub frame: u32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hand: Option<Side>,
    pub score: f32,
    pub bbox: BBox,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mask: Option<CocoRle>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SeedSet {
    pub format: String,
    pub video: VideoRef,
    /// Which seeder made these (`hands`, `file`, `onnx:<model>`, `oracle`), with its version.
    pub producer: String,
    pub seeds: Vec<Seed>,
    /// Every hand the seeder saw, holding something or not.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub hands: Vec<HandBox>,
}

impl SeedSet {
    pub fn new(video: VideoRef, producer: impl Into<String>, seeds: Vec<Seed>) -> Self {
        Self {
            format: SEEDSET_FORMAT.to_string(),
            video,
            producer: producer.into(),
            seeds,
            hands: Vec::new(),
        }
    }

    pub fn validate(&self) -> Result<()> {
        ensure!(
            self.format == SEEDSET_FORMAT,
            "seed set format is {:?}, expected {SEEDSET_FORMAT:?}",
            self.format
        );
        let v = &self.video;
        for (i, s) in self.seeds.iter().enumerate() {
            ensure!(
                s.frame < v.num_frames,
                "seeds[{i}]: frame {} is out of range (video has {} frames)",
                s.frame,
                v.num_frames
            );
            ensure!(
                s.bbox.is_finite() && !s.bbox.is_empty(),
                "seeds[{i}]: box {:?} is empty or not finite",
                s.bbox
            );
            ensure!(s.score.is_finite(), "seeds[{i}]: score is not finite");
            if let Some(m) = &s.mask {
                ensure!(
                    m.size == [v.height, v.width],
                    "seeds[{i}]: mask size {:?} (h, w) does not match the video's [{}, {}]",
                    m.size,
                    v.height,
                    v.width
                );
            }
        }
        Ok(())
    }

    /// Frames holding at least one seed.
    pub fn seed_frames(&self) -> usize {
        let mut f: Vec<u32> = self.seeds.iter().map(|s| s.frame).collect();
        f.sort_unstable();
        f.dedup();
        f.len()
    }

    pub fn load(path: &Path) -> Result<SeedSet> {
        let set: SeedSet = crate::util::read_json_gz(path)?;
        set.validate()
            .with_context(|| format!("invalid seed set {}", path.display()))?;
        Ok(set)
    }

    pub fn save(&self, path: &Path) -> Result<()> {
        crate::util::write_json_gz(path, self)
    }
}
