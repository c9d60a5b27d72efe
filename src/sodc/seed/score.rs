//! How good a seed set is: against synthetic ground truth (masks of held objects, hands) or a
//! hand-made box annotation of a real clip.
//!
//! Precision: seeds whose mask (box, without a mask) overlaps a held object by IoU ≥ 0.5.
//! Recall: held object-frames with at least one such seed — over all frames, and over the
//! frames the seeder examined (SAM ran there), since a capped SAM budget skips frames by design.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use anyhow::{Context, Result, ensure};
use serde::{Deserialize, Serialize};

use super::SeedSet;
use super::hands::HandObservation;
use crate::primitives::{BBox, Mask, Side};
use crate::synth::GroundTruth;
use crate::synth::gt::HeldBy;

pub const IOU: f64 = 0.5;

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ObjectScore {
    pub object: String,
    pub held_frames: usize,
    pub examined_held_frames: usize,
    pub recalled_frames: usize,
    pub seeds: usize,
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SeedScore {
    pub seeds: usize,
    /// Seeds on frames the reference covers (all, for synthetic ground truth).
    pub scored_seeds: usize,
    pub correct: usize,
    pub precision: f64,
    pub held_object_frames: usize,
    pub recalled: usize,
    pub recall: f64,
    pub examined_held_object_frames: usize,
    pub examined_recalled: usize,
    pub recall_examined: f64,
    /// Mean IoU of the correct seeds with their object.
    pub mean_iou_correct: f64,
    /// Objects ever held / with at least one correct seed.
    pub objects_held: usize,
    pub objects_seeded: usize,
    pub per_object: Vec<ObjectScore>,
}

impl SeedScore {
    pub fn summary(&self) -> String {
        format!(
            "precision {:.3} ({}/{} seeds, mean IoU {:.3}); recall {:.3} of {} held object-frames, \
             {:.3} of the {} on examined frames; objects seeded {}/{}",
            self.precision,
            self.correct,
            self.scored_seeds,
            self.mean_iou_correct,
            self.recall,
            self.held_object_frames,
            self.recall_examined,
            self.examined_held_object_frames,
            self.objects_seeded,
            self.objects_held
        )
    }
}

fn ratio(a: usize, b: usize) -> f64 {
    if b == 0 { 0.0 } else { a as f64 / b as f64 }
}

/// One reference object in one source frame.
struct RefObject {
    object: usize,
    held: bool,
    mask: Option<Mask>,
    bbox: BBox,
}

/// Score against references per source frame (`refs`), masks at the seed set's size.
fn score(
    set: &SeedSet,
    names: &[String],
    refs: &BTreeMap<u32, Vec<RefObject>>,
    examined: Option<&BTreeSet<u32>>,
) -> Result<SeedScore> {
    let v = &set.video;
    let mut s = SeedScore {
        seeds: set.seeds.len(),
        per_object: names
            .iter()
            .map(|n| ObjectScore {
                object: n.clone(),
                ..ObjectScore::default()
            })
            .collect(),
        ..SeedScore::default()
    };
    // Sequence positions the seeder examined, as source frames.
    let examined_src: Option<BTreeSet<u32>> =
        examined.map(|e| e.iter().map(|&p| set.source_frame(p)).collect());
    let mut recalled: BTreeSet<(u32, usize)> = BTreeSet::new();
    let mut iou_sum = 0.0;
    for seed in &set.seeds {
        let src = set.source_frame(seed.frame);
        let Some(objs) = refs.get(&src) else { continue };
        s.scored_seeds += 1;
        let mask = match &seed.mask {
            Some(m) => Some(Mask::from_coco(m).context("seed mask")?),
            None => None,
        };
        let mut best: Option<(usize, f64)> = None;
        for o in objs.iter().filter(|o| o.held) {
            let iou = match (&mask, &o.mask) {
                (Some(a), Some(b)) => a.iou(b)?,
                _ => seed.bbox.iou(&o.bbox) as f64,
            };
            if best.is_none_or(|(_, b)| iou > b) {
                best = Some((o.object, iou));
            }
        }
        if let Some((obj, iou)) = best.filter(|(_, iou)| *iou >= IOU) {
            s.correct += 1;
            iou_sum += iou;
            s.per_object[obj].seeds += 1;
            recalled.insert((src, obj));
        }
    }
    for (&f, objs) in refs {
        let looked = examined_src.as_ref().is_none_or(|e| e.contains(&f));
        for o in objs.iter().filter(|o| o.held) {
            let hit = recalled.contains(&(f, o.object));
            s.held_object_frames += 1;
            s.recalled += hit as usize;
            let po = &mut s.per_object[o.object];
            po.held_frames += 1;
            po.recalled_frames += hit as usize;
            if looked {
                s.examined_held_object_frames += 1;
                s.examined_recalled += hit as usize;
                po.examined_held_frames += 1;
            }
        }
    }
    let _ = v;
    s.precision = ratio(s.correct, s.scored_seeds);
    s.recall = ratio(s.recalled, s.held_object_frames);
    s.recall_examined = ratio(s.examined_recalled, s.examined_held_object_frames);
    s.mean_iou_correct = if s.correct == 0 {
        0.0
    } else {
        iou_sum / s.correct as f64
    };
    s.objects_held = s.per_object.iter().filter(|o| o.held_frames > 0).count();
    s.objects_seeded = s.per_object.iter().filter(|o| o.seeds > 0).count();
    Ok(s)
}

/// Against a synthetic demonstration's ground truth.
pub fn score_synth(
    set: &SeedSet,
    gt: &GroundTruth,
    examined: Option<&BTreeSet<u32>>,
) -> Result<SeedScore> {
    let (w, h) = (set.video.width, set.video.height);
    let names: Vec<String> = gt
        .objects
        .iter()
        .map(|o| format!("{} {}", o.id, o.name))
        .collect();
    let wanted: BTreeSet<u32> = (0..set.video.num_frames)
        .map(|p| set.source_frame(p))
        .collect();
    let mut refs: BTreeMap<u32, Vec<RefObject>> = BTreeMap::new();
    for f in &gt.frames {
        if !wanted.contains(&(f.index as u32)) {
            continue;
        }
        let mut objs = Vec::new();
        for o in &f.objects {
            let (Some(b), true) = (o.bbox, o.area > 0) else {
                continue;
            };
            let held = o.held_by != HeldBy::None;
            // Only held objects are matched; others are decoded lazily never.
            let mask = if held {
                let m = Mask::from_coco(&o.mask)
                    .with_context(|| format!("ground truth frame {} object {}", f.index, o.id))?;
                Some(if (m.width(), m.height()) == (w, h) {
                    m
                } else {
                    m.resize(w, h)
                })
            } else {
                None
            };
            let (sx, sy) = (w as f32 / gt.width as f32, h as f32 / gt.height as f32);
            objs.push(RefObject {
                object: o.id as usize,
                held,
                mask,
                bbox: b.scale(sx, sy),
            });
        }
        refs.insert(f.index as u32, objs);
    }
    score(set, &names, &refs, examined)
}

pub const BOX_ANNOTATION_FORMAT: &str = "showtell-box-annotation/1";

/// Boxes of held objects in some frames of a real clip, drawn and checked by a person.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoxAnnotation {
    pub format: String,
    /// The clip, as a path relative to the repository root.
    pub video: String,
    pub video_sha256: String,
    /// Source frame size.
    pub width: u32,
    pub height: u32,
    /// How the boxes were made and checked.
    pub method: String,
    pub objects: Vec<String>,
    pub frames: Vec<AnnotatedFrame>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AnnotatedFrame {
    /// Source frame index.
    pub frame: u32,
    /// Object name → `[x0, y0, x1, y1]` of its visible pixels, source pixels.
    pub boxes: BTreeMap<String, [f32; 4]>,
    /// Objects in a hand in this frame (default: all annotated ones).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub held: Option<Vec<String>>,
}

impl BoxAnnotation {
    pub fn load(path: &Path) -> Result<Self> {
        let a: BoxAnnotation = crate::util::read_json(path)?;
        a.validate()
            .with_context(|| format!("invalid box annotation {}", path.display()))?;
        Ok(a)
    }

    pub fn validate(&self) -> Result<()> {
        ensure!(
            self.format == BOX_ANNOTATION_FORMAT,
            "field `format` is {:?}, expected {BOX_ANNOTATION_FORMAT:?}",
            self.format
        );
        let mut last = None;
        for (i, f) in self.frames.iter().enumerate() {
            ensure!(
                last.is_none_or(|l| f.frame > l),
                "frames[{i}]: frame {} is not after the previous one",
                f.frame
            );
            last = Some(f.frame);
            for (name, b) in &f.boxes {
                ensure!(
                    self.objects.contains(name),
                    "frames[{i}]: unknown object {name:?} (objects: {:?})",
                    self.objects
                );
                let bb = BBox::new(b[0], b[1], b[2], b[3]);
                ensure!(
                    !bb.is_empty() && b[2] <= self.width as f32 && b[3] <= self.height as f32,
                    "frames[{i}].boxes.{name} {b:?} is empty or outside {}×{}",
                    self.width,
                    self.height
                );
            }
            for name in f.held.iter().flatten() {
                ensure!(
                    f.boxes.contains_key(name),
                    "frames[{i}]: held object {name:?} has no box"
                );
            }
        }
        Ok(())
    }
}

/// Against a box annotation (seed boxes vs annotated boxes, scaled to the seed set's size).
pub fn score_boxes(
    set: &SeedSet,
    ann: &BoxAnnotation,
    examined: Option<&BTreeSet<u32>>,
) -> Result<SeedScore> {
    let (sx, sy) = (
        set.video.width as f32 / ann.width as f32,
        set.video.height as f32 / ann.height as f32,
    );
    let mut refs: BTreeMap<u32, Vec<RefObject>> = BTreeMap::new();
    let read: BTreeSet<u32> = (0..set.video.num_frames)
        .map(|p| set.source_frame(p))
        .collect();
    for f in &ann.frames {
        if !read.contains(&f.frame) {
            continue;
        }
        let objs = f
            .boxes
            .iter()
            .filter_map(|(name, b)| {
                let object = ann.objects.iter().position(|o| o == name)?;
                Some(RefObject {
                    object,
                    held: f.held.as_ref().is_none_or(|h| h.contains(name)),
                    mask: None,
                    bbox: BBox::new(b[0], b[1], b[2], b[3]).scale(sx, sy),
                })
            })
            .collect();
        refs.insert(f.frame, objs);
    }
    // Box seeds against boxes: drop the masks' pixel IoU path.
    let mut boxes_only = set.clone();
    for s in &mut boxes_only.seeds {
        s.mask = None;
    }
    score(&boxes_only, &ann.objects, &refs, examined)
}

/// Hands in synthetic ground truth that the detector found, and how its decisions compare.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct HandScore {
    /// GT hands with palm or fingers in view (at least `min_pixels`).
    pub gt_hands: usize,
    pub detected: usize,
    pub detection_rate: f64,
    /// Detections matching no GT hand.
    pub false_hands: usize,
    /// Among matched hands: the side agrees.
    pub side_correct: usize,
    /// Grasp decision on matched hands vs GT `holding`.
    pub holding_and_candidate: usize,
    pub holding_not_candidate: usize,
    pub empty_and_candidate: usize,
    pub empty_not_candidate: usize,
}

impl HandScore {
    pub fn summary(&self) -> String {
        format!(
            "hands detected {}/{} ({:.3}), {} false, side right {}/{}; grasp decision on found \
             hands: holding→candidate {}, holding→not {}, empty→candidate {}, empty→not {}",
            self.detected,
            self.gt_hands,
            self.detection_rate,
            self.false_hands,
            self.side_correct,
            self.detected,
            self.holding_and_candidate,
            self.holding_not_candidate,
            self.empty_and_candidate,
            self.empty_not_candidate
        )
    }
}

/// Match detections to GT hands per frame (box IoU ≥ 0.3, greedy by IoU).
pub fn score_hands(
    obs: &[HandObservation],
    set: &SeedSet,
    gt: &GroundTruth,
    min_pixels: u64,
) -> Result<HandScore> {
    let (sx, sy) = (
        set.video.width as f32 / gt.width as f32,
        set.video.height as f32 / gt.height as f32,
    );
    let mut by_frame: BTreeMap<u32, Vec<&HandObservation>> = BTreeMap::new();
    for o in obs {
        by_frame
            .entry(set.source_frame(o.frame))
            .or_default()
            .push(o);
    }
    let looked: BTreeSet<u32> = (0..set.video.num_frames)
        .map(|p| set.source_frame(p))
        .collect();
    let mut s = HandScore::default();
    for f in &gt.frames {
        if !looked.contains(&(f.index as u32)) {
            continue;
        }
        let dets = by_frame.get(&(f.index as u32)).cloned().unwrap_or_default();
        let gts: Vec<(Side, BBox, bool)> = f
            .hands
            .iter()
            .filter_map(|h| {
                let b = h.bbox?;
                let area = crate::primitives::Rle::from_coco(&h.mask).ok()?.area();
                (area >= min_pixels).then_some((h.side, b.scale(sx, sy), h.holding.is_some()))
            })
            .collect();
        s.gt_hands += gts.len();
        let mut pairs: Vec<(f32, usize, usize)> = Vec::new();
        for (gi, g) in gts.iter().enumerate() {
            for (di, d) in dets.iter().enumerate() {
                let iou = g.1.iou(&d.bbox);
                if iou >= 0.3 {
                    pairs.push((iou, gi, di));
                }
            }
        }
        pairs.sort_by(|a, b| b.0.total_cmp(&a.0));
        let (mut gu, mut du) = (vec![false; gts.len()], vec![false; dets.len()]);
        for (_, gi, di) in pairs {
            if gu[gi] || du[di] {
                continue;
            }
            gu[gi] = true;
            du[di] = true;
            s.detected += 1;
            s.side_correct += (gts[gi].0 == dets[di].side) as usize;
            match (gts[gi].2, dets[di].candidate) {
                (true, true) => s.holding_and_candidate += 1,
                (true, false) => s.holding_not_candidate += 1,
                (false, true) => s.empty_and_candidate += 1,
                (false, false) => s.empty_not_candidate += 1,
            }
        }
        s.false_hands += du.iter().filter(|u| !**u).count();
    }
    s.detection_rate = ratio(s.detected, s.gt_hands);
    Ok(s)
}
