//! Tracks: the boundary between tracking (step 2) and consolidation (steps 3–4).
//!
//! A track follows one seed mask forwards or backwards through the video. Lost frames are simply
//! absent from `points`. Masks stay in COCO's compressed RLE string form in memory: a real video
//! yields tens of thousands of track masks, and clustering needs only their boxes; masks are
//! decoded just for the final per-frame vote.
//!
//! The tracker itself ([`run`]): per-frame descriptors ([`features`]) computed once, a shared
//! sparse affinity per frame ([`affinity`]), label propagation for every seed in one forward and
//! one backward pass ([`propagate`]), re-acquisition after loss ([`appearance`]).

pub mod affinity;
pub mod appearance;
pub mod cli;
pub mod features;
pub mod labels;
pub mod propagate;
pub mod run;
pub mod vos;

use std::path::Path;

use anyhow::{Context, Result, bail, ensure};
use serde::{Deserialize, Serialize};

use crate::primitives::{BBox, CocoRle, Mask, Side};

pub const TRACKSET_FORMAT: &str = "showtell-tracks/1";

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Direction {
    Forward,
    Backward,
}

/// Where a track started: the grasp seed it was propagated from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SeedRef {
    /// Frame of the seed mask.
    pub frame: u32,
    /// Index of the seed among all seeds of the video (forward and backward tracks share it).
    pub index: u32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hand: Option<Side>,
    #[serde(default = "one")]
    pub score: f32,
}

fn one() -> f32 {
    1.0
}

/// The tracked object in one frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrackPoint {
    pub frame: u32,
    /// Box of the mask (or the tracker's box when it produces no mask).
    pub bbox: BBox,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mask: Option<CocoRle>,
    #[serde(default = "one")]
    pub confidence: f32,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Track {
    pub id: u32,
    pub seed: SeedRef,
    pub direction: Direction,
    /// Frames where the object was found, strictly increasing by frame.
    pub points: Vec<TrackPoint>,
}

impl Track {
    pub fn point_at(&self, frame: u32) -> Option<&TrackPoint> {
        self.points
            .binary_search_by_key(&frame, |p| p.frame)
            .ok()
            .map(|i| &self.points[i])
    }
}

/// Everything the consolidation stage needs to know about the video the tracks came from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct VideoRef {
    pub num_frames: u32,
    pub width: u32,
    pub height: u32,
    #[serde(default)]
    pub fps: f64,
    /// SHA-256 of the source video (or of the frame list), recorded into dataset manifests.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sha256: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub path: Option<String>,
}

/// A hand the seeder saw (palm and fingers box), carried along so consolidation can tell
/// groups that follow the hand from groups that follow an object.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HandBox {
    pub frame: u32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub side: Option<Side>,
    pub bbox: BBox,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrackSet {
    pub format: String,
    pub video: VideoRef,
    /// Who made these tracks (tracker name and version, or "oracle" for synthetic ones).
    #[serde(default)]
    pub producer: String,
    pub tracks: Vec<Track>,
    /// Hands seen per frame (empty when the seeder reports none).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub hands: Vec<HandBox>,
    /// The pinned models behind these tracks (the tracker's backbone and the seeds' models),
    /// so that a dataset clustered from them names them.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub models: Vec<crate::models::ModelRef>,
}

impl TrackSet {
    pub fn new(video: VideoRef, producer: impl Into<String>, tracks: Vec<Track>) -> Self {
        Self {
            format: TRACKSET_FORMAT.to_string(),
            video,
            producer: producer.into(),
            tracks,
            hands: Vec::new(),
            models: Vec::new(),
        }
    }

    /// Frames that hold at least one seed (the paper's "seed frames").
    pub fn seed_frames(&self) -> Vec<u32> {
        let mut f: Vec<u32> = self.tracks.iter().map(|t| t.seed.frame).collect();
        f.sort_unstable();
        f.dedup();
        f
    }

    /// Check the invariants every later step relies on, with a message naming the offending
    /// track and frame.
    pub fn validate(&self) -> Result<()> {
        ensure!(
            self.format == TRACKSET_FORMAT,
            "track set format is {:?}, expected {TRACKSET_FORMAT:?}",
            self.format
        );
        let v = &self.video;
        ensure!(v.num_frames > 0, "track set video has 0 frames");
        ensure!(
            v.width > 0 && v.height > 0,
            "track set video size is {}x{}",
            v.width,
            v.height
        );
        ensure!(!self.tracks.is_empty(), "track set holds no tracks");
        for (i, h) in self.hands.iter().enumerate() {
            ensure!(
                h.frame < v.num_frames && h.bbox.is_finite(),
                "hands[{i}]: frame {} / box {:?} invalid (video has {} frames)",
                h.frame,
                h.bbox,
                v.num_frames
            );
        }
        let mut ids = std::collections::HashSet::new();
        for t in &self.tracks {
            ensure!(ids.insert(t.id), "track id {} appears twice", t.id);
            ensure!(
                t.seed.frame < v.num_frames,
                "track {}: seed frame {} is out of range (video has {} frames)",
                t.id,
                t.seed.frame,
                v.num_frames
            );
            let mut last: Option<u32> = None;
            for p in &t.points {
                ensure!(
                    p.frame < v.num_frames,
                    "track {}: frame {} is out of range (video has {} frames)",
                    t.id,
                    p.frame,
                    v.num_frames
                );
                if let Some(l) = last {
                    ensure!(
                        p.frame > l,
                        "track {}: frames not strictly increasing ({} after {})",
                        t.id,
                        p.frame,
                        l
                    );
                }
                last = Some(p.frame);
                ensure!(
                    p.bbox.is_finite() && p.bbox.x1 >= p.bbox.x0 && p.bbox.y1 >= p.bbox.y0,
                    "track {} frame {}: invalid box {:?}",
                    t.id,
                    p.frame,
                    p.bbox
                );
                ensure!(
                    p.confidence.is_finite(),
                    "track {} frame {}: confidence is not finite",
                    t.id,
                    p.frame
                );
                if let Some(m) = &p.mask {
                    ensure!(
                        m.size == [v.height, v.width],
                        "track {} frame {}: mask size {}x{} (h x w) does not match the video's {}x{}",
                        t.id,
                        p.frame,
                        m.size[0],
                        m.size[1],
                        v.height,
                        v.width
                    );
                }
            }
        }
        Ok(())
    }

    /// Read JSON or gzipped JSON ([`crate::util::read_json_gz`]) and validate.
    pub fn load(path: &Path) -> Result<TrackSet> {
        let set: TrackSet = crate::util::read_json_gz(path)?;
        set.validate()
            .with_context(|| format!("invalid track set {}", path.display()))?;
        Ok(set)
    }

    /// Write JSON, gzip-compressed when the name ends in `.gz`; atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        crate::util::write_json_gz(path, self)
    }
}

impl TrackPoint {
    /// Point from a mask; the box is the mask's tight box. `None` when the mask is empty.
    pub fn from_mask(frame: u32, mask: &Mask, confidence: f32) -> Option<TrackPoint> {
        Some(TrackPoint {
            frame,
            bbox: mask.bbox()?,
            mask: Some(mask.to_coco()),
            confidence,
        })
    }

    /// The mask, or the filled box when the tracker gave none.
    pub fn decode_mask(&self, width: u32, height: u32) -> Result<Mask> {
        match &self.mask {
            Some(m) => {
                let mask = Mask::from_coco(m)?;
                if mask.width() != width || mask.height() != height {
                    bail!(
                        "mask is {}x{}, expected {width}x{height}",
                        mask.width(),
                        mask.height()
                    );
                }
                Ok(mask)
            }
            None => Ok(Mask::from_box(width, height, &self.bbox)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small_set() -> TrackSet {
        let m = Mask::from_box(32, 24, &BBox::new(4.0, 4.0, 12.0, 10.0));
        let t = Track {
            id: 0,
            seed: SeedRef {
                frame: 1,
                index: 0,
                hand: Some(Side::Left),
                score: 0.9,
            },
            direction: Direction::Forward,
            points: vec![
                TrackPoint::from_mask(1, &m, 1.0).unwrap(),
                TrackPoint::from_mask(2, &m, 0.8).unwrap(),
            ],
        };
        TrackSet::new(
            VideoRef {
                num_frames: 3,
                width: 32,
                height: 24,
                fps: 10.0,
                sha256: None,
                path: None,
            },
            "test",
            vec![t],
        )
    }

    #[test]
    fn save_load_round_trip_plain_and_gz() {
        let dir = tempfile::tempdir().unwrap();
        let set = small_set();
        for name in ["t.json", "t.json.gz"] {
            let p = dir.path().join(name);
            set.save(&p).unwrap();
            assert_eq!(TrackSet::load(&p).unwrap(), set);
        }
        assert_eq!(
            set.tracks[0].points[1].decode_mask(32, 24).unwrap().area(),
            48
        );
    }

    #[test]
    fn invalid_sets_are_rejected_with_specific_errors() {
        let mut s = small_set();
        s.tracks[0].points[1].frame = 7;
        let e = format!("{:#}", s.validate().unwrap_err());
        assert!(e.contains("frame 7 is out of range"), "{e}");

        let mut s = small_set();
        s.tracks[0].points[0].mask = Some(Mask::new(10, 10).to_coco());
        let e = format!("{:#}", s.validate().unwrap_err());
        assert!(e.contains("does not match"), "{e}");

        let mut s = small_set();
        s.tracks.clear();
        assert!(s.validate().is_err());

        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("bad.json");
        std::fs::write(&p, b"{\"format\": 3}").unwrap();
        let e = format!("{:#}", TrackSet::load(&p).unwrap_err());
        assert!(e.contains("bad.json"), "{e}");
    }
}
