//! Ground truth written next to every synthetic video (`gt.json`), and its COCO view
//! (`coco_gt.json`). These types are the contract with every later stage.
//!
//! Conventions:
//! - Manipulated objects are numbered by first grasp: id 0 is grasped first. Test scenes keep
//!   the demonstration's ids. Other roles get the ids after them.
//! - `bbox`/`mask` describe the *visible* pixels (occluders removed); `visible_fraction` is
//!   visible / unoccluded area, both counted inside the frame, so leaving the frame is not
//!   counted as occlusion.
//! - Frame `index` is the position in the video; `timestamp = index / fps` seconds.

use std::path::Path;

use anyhow::{Context, Result, ensure};
use serde::{Deserialize, Serialize};

pub use crate::coco::{CocoAnnotation, CocoCategory, CocoGt, CocoImage};
use crate::primitives::{BBox, CocoRle};

use super::design::DesignSpec;
pub use super::hand::Side;

/// Value of [`GroundTruth::format`] this module writes and reads.
pub const GT_FORMAT: &str = "showtell-synth-gt/1";

/// COCO annotations are kept only when at least this many pixels of the object are visible:
/// fewer (a sliver behind a finger, a corner at the frame edge) is not a fair detection target.
pub const COCO_MIN_VISIBLE_PIXELS: u64 = 100;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// Grasped at least once by the demonstrator; the detector's classes.
    Manipulated,
    /// A novel object like the manipulated ones, present but never touched.
    Untouched,
    /// An everyday or unrelated object, never touched.
    Distractor,
    /// A place location.
    Tray,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SceneKind {
    /// A demonstration with a person handling objects.
    Demonstration,
    /// A robot-camera-like clip without hands, for testing a detector.
    TestScene,
    /// A test-scene-like clip with none of the demonstration's objects: negatives for training.
    Workspace,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HeldBy {
    None,
    Left,
    Right,
}

impl From<Option<Side>> for HeldBy {
    fn from(s: Option<Side>) -> Self {
        match s {
            None => HeldBy::None,
            Some(Side::Left) => HeldBy::Left,
            Some(Side::Right) => HeldBy::Right,
        }
    }
}

/// The encoded frames: `video.mp4`, or a folder `frames/` of `NNNNN.png|jpg`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct VideoRef {
    /// `"mp4"`, `"png"` or `"jpg"`.
    pub format: String,
    /// Relative to the directory of `gt.json`: `video.mp4` or `frames`.
    pub path: String,
    /// SHA-256 of the MP4 file; for a frame folder, of the text `"<name> <sha256>\n"` per frame.
    pub sha256: String,
}

/// Where a test scene's objects came from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SourceDemo {
    /// SHA-256 of the demonstration's `gt.json`.
    pub gt_sha256: String,
    pub seed: u64,
    pub preset: String,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObjectInfo {
    pub id: u32,
    pub name: String,
    pub role: Role,
    pub design: DesignSpec,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObjectFrame {
    pub id: u32,
    /// Box of the visible mask; `None` when nothing is visible.
    pub bbox: Option<BBox>,
    pub mask: CocoRle,
    /// Visible pixels.
    pub area: u64,
    pub visible_fraction: f32,
    pub held_by: HeldBy,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HandFrame {
    pub side: Side,
    /// Box of the visible palm, thumb and fingers; `None` when only the arm is in view.
    pub bbox: Option<BBox>,
    /// Visible palm, thumb and fingers.
    pub mask: CocoRle,
    /// Visible forearm, upper arm and sleeve.
    pub arm_mask: CocoRle,
    /// MediaPipe order: wrist, thumb CMC/MCP/IP/tip, then index, middle, ring, pinky
    /// MCP/PIP/DIP/tip; pixels, possibly outside the frame or occluded.
    pub keypoints: Vec<[f32; 2]>,
    /// Object id in this hand.
    pub holding: Option<u32>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameGt {
    pub index: usize,
    pub timestamp: f64,
    /// Every object of the scene, in id order.
    pub objects: Vec<ObjectFrame>,
    /// Hands with any pixel in view.
    pub hands: Vec<HandFrame>,
}

/// Frames `first_frame..=last_frame` during which `hand` holds `object`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GraspInterval {
    pub object: u32,
    pub hand: Side,
    pub first_frame: usize,
    pub last_frame: usize,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GroundTruth {
    /// [`GT_FORMAT`].
    pub format: String,
    /// `showtell <version> synth/<renderer version>`; designs are rebuilt only by the same
    /// renderer version.
    pub generator: String,
    /// Says plainly that this is not real footage.
    pub synthetic: bool,
    pub kind: SceneKind,
    pub seed: u64,
    pub preset: String,
    pub width: u32,
    pub height: u32,
    pub fps: f64,
    pub frame_count: usize,
    pub video: VideoRef,
    pub source_demo: Option<SourceDemo>,
    pub objects: Vec<ObjectInfo>,
    pub frames: Vec<FrameGt>,
    pub grasps: Vec<GraspInterval>,
    /// Object ids in the order they are first grasped (`[0, 1, 2, …]` by construction).
    pub grasp_order: Vec<u32>,
}

impl GroundTruth {
    /// Read and check a `gt.json`.
    pub fn load(path: &Path) -> Result<Self> {
        let gt: GroundTruth = crate::util::read_json(path)?;
        gt.validate()
            .with_context(|| format!("invalid ground truth in {}", path.display()))?;
        Ok(gt)
    }

    /// Internal consistency: the format, ids, per-frame lists and intervals agree.
    pub fn validate(&self) -> Result<()> {
        ensure!(
            self.format == GT_FORMAT,
            "field `format` is {:?}, expected {GT_FORMAT:?}",
            self.format
        );
        ensure!(
            self.frames.len() == self.frame_count,
            "field `frame_count` is {} but `frames` has {} entries",
            self.frame_count,
            self.frames.len()
        );
        for (k, o) in self.objects.iter().enumerate() {
            ensure!(
                o.id as usize == k,
                "objects[{k}].id is {}, expected {k} (ids are dense and in order)",
                o.id
            );
        }
        for f in &self.frames {
            ensure!(
                f.objects.len() == self.objects.len(),
                "frames[{}].objects has {} entries, expected one per object ({})",
                f.index,
                f.objects.len(),
                self.objects.len()
            );
            for (k, o) in f.objects.iter().enumerate() {
                ensure!(
                    o.mask.size == [self.height, self.width],
                    "frames[{}].objects[{k}].mask.size is {:?}, expected [{}, {}]",
                    f.index,
                    o.mask.size,
                    self.height,
                    self.width
                );
            }
        }
        for g in &self.grasps {
            ensure!(
                (g.object as usize) < self.objects.len()
                    && g.first_frame <= g.last_frame
                    && g.last_frame < self.frame_count,
                "grasp interval {g:?} does not fit {} objects and {} frames",
                self.objects.len(),
                self.frame_count
            );
        }
        Ok(())
    }

    pub fn manipulated(&self) -> impl Iterator<Item = &ObjectInfo> {
        self.objects.iter().filter(|o| o.role == Role::Manipulated)
    }

    /// COCO file name of frame `index` (a frame file, or `video.mp4#NNNNN` for a video).
    pub fn frame_name(&self, index: usize) -> String {
        match self.video.format.as_str() {
            "mp4" => format!("{}#{index:05}", self.video.path),
            ext => format!("{}/{index:05}.{ext}", self.video.path),
        }
    }

    /// COCO detection ground truth for the manipulated objects; image id = `image_id_base +
    /// frame index`, category id = object id + 1, name `object_<id>`.
    pub fn to_coco(&self, image_id_base: u64, file_prefix: &str) -> CocoGt {
        let mut coco = empty_coco(self.coco_categories());
        self.append_coco(&mut coco, image_id_base, file_prefix);
        coco
    }

    pub fn coco_categories(&self) -> Vec<CocoCategory> {
        self.manipulated()
            .map(|o| CocoCategory {
                id: o.id as i64 + 1,
                name: format!("object_{}", o.id),
                supercategory: Some("manipulated".into()),
            })
            .collect()
    }

    /// Add this video's images and annotations to `coco` (annotation ids continue from it).
    pub fn append_coco(&self, coco: &mut CocoGt, image_id_base: u64, file_prefix: &str) {
        let manipulated: Vec<bool> = self
            .objects
            .iter()
            .map(|o| o.role == Role::Manipulated)
            .collect();
        for f in &self.frames {
            let image_id = image_id_base + f.index as u64;
            coco.images.push(CocoImage {
                id: image_id as i64,
                file_name: Some(format!("{file_prefix}{}", self.frame_name(f.index))),
                width: Some(self.width),
                height: Some(self.height),
                frame_index: Some(f.index),
            });
            for o in &f.objects {
                let Some(b) = o.bbox else { continue };
                if !manipulated[o.id as usize] || o.area < COCO_MIN_VISIBLE_PIXELS {
                    continue;
                }
                let id = coco.annotations.len() as i64 + 1;
                let [x, y, w, h] = b.to_xywh();
                coco.annotations.push(CocoAnnotation {
                    id,
                    image_id: image_id as i64,
                    category_id: o.id as i64 + 1,
                    bbox: [x as f64, y as f64, w as f64, h as f64],
                    area: o.area as f64,
                    iscrowd: 0,
                    segmentation: serde_json::to_value(&o.mask).ok(),
                });
            }
        }
    }
}

/// An empty COCO dataset saying what it is, for [`GroundTruth::append_coco`] to fill.
pub fn empty_coco(categories: Vec<CocoCategory>) -> CocoGt {
    CocoGt {
        info: Some(serde_json::json!({
            "description": "showtell synthetic ground truth (manipulated objects only)",
            "version": GT_FORMAT,
        })),
        images: Vec::new(),
        annotations: Vec::new(),
        categories,
    }
}

/// Index of a set of test scenes written by `showtell synth --test-of`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TestSet {
    pub format: String,
    pub generator: String,
    pub synthetic: bool,
    pub source_demo: SourceDemo,
    pub seed: u64,
    /// Scene directories, relative to the test set's directory.
    pub scenes: Vec<String>,
    /// Image ids in the combined `coco_gt.json` are `scene_index * TEST_IMAGE_ID_STRIDE + frame`.
    pub image_id_stride: u64,
}

/// See [`TestSet::image_id_stride`].
pub const TEST_IMAGE_ID_STRIDE: u64 = 100_000;
