//! How good a SODC dataset is, measured against ground truth (synthetic videos, or a hand-made
//! annotation of a real one).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::assemble::DatasetItem;
use super::seed::Sampling;
use super::seed::score::BoxAnnotation;
use crate::primitives::BBox;

/// One ground-truth object in one frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GtBox {
    pub frame: u32,
    pub object: u32,
    pub bbox: BBox,
    /// Visible share of the object (1 when unknown).
    pub visible_fraction: f32,
    /// Whether the object was handled in the demonstration (distractors and untouched objects
    /// must not become labels).
    pub manipulated: bool,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MetricParams {
    /// A dataset box is correct when its IoU with the GT box reaches this.
    pub iou: f32,
    /// GT object-frames count towards recall only when at least this share is visible.
    pub min_visible: f32,
}

impl Default for MetricParams {
    fn default() -> Self {
        Self {
            iou: 0.5,
            min_visible: 0.25,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LabelMatch {
    pub label: u32,
    /// GT object this label stands for (most IoU-matched items), if any.
    pub object: Option<u32>,
    pub manipulated: bool,
    pub items: u32,
    /// Items whose box matches the assigned object's GT box.
    pub correct: u32,
    /// Items whose best-overlapping GT object is the assigned one.
    pub pure: u32,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DatasetMetrics {
    /// Share of dataset boxes with IoU ≥ `iou` to the GT box of their label's object.
    pub precision: f64,
    /// Share of visible GT object-frames of manipulated objects covered by a correct box.
    pub recall: f64,
    /// Share of dataset boxes whose best-overlapping GT object is their label's object.
    pub purity: f64,
    pub items: usize,
    pub gt_visible: usize,
    pub manipulated_objects: usize,
    /// Manipulated GT objects that exactly one label stands for.
    pub found_once: usize,
    /// Manipulated GT objects no label stands for.
    pub missed: Vec<u32>,
    /// Manipulated GT objects several labels stand for.
    pub split: Vec<u32>,
    /// Labels standing for a distractor or an untouched object.
    pub distractor_labels: Vec<u32>,
    /// Labels matching no GT object at all.
    pub unmatched_labels: Vec<u32>,
    pub labels: Vec<LabelMatch>,
}

impl DatasetMetrics {
    /// The consolidation issue's bar: precision ≥ 0.95, recall ≥ 0.90, every manipulated object
    /// found exactly once, no distractor labelled.
    pub fn meets_bar(&self) -> bool {
        self.precision >= 0.95
            && self.recall >= 0.90
            && self.found_once == self.manipulated_objects
            && self.distractor_labels.is_empty()
            && self.unmatched_labels.is_empty()
    }
}

pub fn evaluate(items: &[DatasetItem], gt: &[GtBox], p: &MetricParams) -> DatasetMetrics {
    let mut gt_by_frame: BTreeMap<u32, Vec<&GtBox>> = BTreeMap::new();
    for g in gt {
        gt_by_frame.entry(g.frame).or_default().push(g);
    }
    let manipulated: BTreeMap<u32, bool> = gt.iter().map(|g| (g.object, g.manipulated)).collect();
    let iou_with = |it: &DatasetItem, object: u32| -> f32 {
        gt_by_frame
            .get(&it.frame)
            .and_then(|gs| gs.iter().find(|g| g.object == object))
            .map_or(0.0, |g| g.bbox.iou(&it.bbox))
    };
    let best_object = |it: &DatasetItem| -> Option<(u32, f32)> {
        gt_by_frame.get(&it.frame).and_then(|gs| {
            gs.iter()
                .map(|g| (g.object, g.bbox.iou(&it.bbox)))
                .max_by(|a, b| a.1.total_cmp(&b.1).then(b.0.cmp(&a.0)))
        })
    };

    // Assign each label to the GT object most of its items match.
    let mut votes: BTreeMap<u32, BTreeMap<u32, u32>> = BTreeMap::new();
    for it in items {
        let entry = votes.entry(it.label).or_default();
        if let Some((o, iou)) = best_object(it)
            && iou >= p.iou
        {
            *entry.entry(o).or_default() += 1;
        }
    }
    let mut labels: Vec<LabelMatch> = votes
        .iter()
        .map(|(&label, v)| {
            let object = v
                .iter()
                .max_by(|a, b| a.1.cmp(b.1).then(b.0.cmp(a.0)))
                .map(|(o, _)| *o);
            LabelMatch {
                label,
                object,
                manipulated: object.is_some_and(|o| manipulated.get(&o).copied().unwrap_or(false)),
                items: 0,
                correct: 0,
                pure: 0,
            }
        })
        .collect();
    let idx: BTreeMap<u32, usize> = labels
        .iter()
        .enumerate()
        .map(|(i, l)| (l.label, i))
        .collect();

    // Per item correctness and purity; covered GT object-frames.
    let mut covered: std::collections::HashSet<(u32, u32)> = Default::default();
    for it in items {
        let lm = &mut labels[idx[&it.label]];
        lm.items += 1;
        let Some(o) = lm.object else { continue };
        if iou_with(it, o) >= p.iou {
            lm.correct += 1;
            covered.insert((it.frame, o));
        }
        if best_object(it).is_some_and(|(b, iou)| b == o && iou > 0.0) {
            lm.pure += 1;
        }
    }

    let visible: Vec<&GtBox> = gt
        .iter()
        .filter(|g| g.manipulated && g.visible_fraction >= p.min_visible)
        .collect();
    let hit = visible
        .iter()
        .filter(|g| covered.contains(&(g.frame, g.object)))
        .count();

    let manip_objects: Vec<u32> = manipulated
        .iter()
        .filter(|(_, m)| **m)
        .map(|(o, _)| *o)
        .collect();
    let count_for = |o: u32| labels.iter().filter(|l| l.object == Some(o)).count();
    let n_items = items.len();
    let correct: u32 = labels.iter().map(|l| l.correct).sum();
    let pure: u32 = labels.iter().map(|l| l.pure).sum();
    DatasetMetrics {
        precision: ratio(correct as usize, n_items),
        recall: ratio(hit, visible.len()),
        purity: ratio(pure as usize, n_items),
        items: n_items,
        gt_visible: visible.len(),
        manipulated_objects: manip_objects.len(),
        found_once: manip_objects.iter().filter(|o| count_for(**o) == 1).count(),
        missed: manip_objects
            .iter()
            .copied()
            .filter(|o| count_for(*o) == 0)
            .collect(),
        split: manip_objects
            .iter()
            .copied()
            .filter(|o| count_for(*o) > 1)
            .collect(),
        distractor_labels: labels
            .iter()
            .filter(|l| l.object.is_some() && !l.manipulated)
            .map(|l| l.label)
            .collect(),
        unmatched_labels: labels
            .iter()
            .filter(|l| l.object.is_none())
            .map(|l| l.label)
            .collect(),
        labels,
    }
}

/// A hand-checked box annotation of a real clip as ground truth for [`evaluate`]: its frames
/// mapped to dataset positions through `sampling` (annotated frames that were not read are left
/// out), its boxes scaled to the dataset's `size`. Every annotated object is a manipulated one.
pub fn annotation_gt(
    ann: &BoxAnnotation,
    sampling: Option<&Sampling>,
    size: (u32, u32),
) -> Vec<GtBox> {
    let (sx, sy) = (
        size.0 as f32 / ann.width as f32,
        size.1 as f32 / ann.height as f32,
    );
    let mut gt = Vec::new();
    for f in &ann.frames {
        let frame = match sampling {
            Some(s) => match s.position(f.frame) {
                Some(p) => p,
                None => continue,
            },
            None => f.frame,
        };
        for (name, b) in &f.boxes {
            let Some(object) = ann.objects.iter().position(|o| o == name) else {
                continue;
            };
            gt.push(GtBox {
                frame,
                object: object as u32,
                bbox: BBox::new(b[0], b[1], b[2], b[3]).scale(sx, sy),
                visible_fraction: 1.0,
                manipulated: true,
            });
        }
    }
    gt
}

/// Mean box IoU of each matched label's items with its object's GT box, over the frames that
/// have GT (a frame where the object has no GT box is left out): `(label, object, items, mean)`.
pub fn label_box_iou(
    items: &[DatasetItem],
    gt: &[GtBox],
    m: &DatasetMetrics,
) -> Vec<(u32, u32, usize, f64)> {
    let boxes: BTreeMap<(u32, u32), BBox> =
        gt.iter().map(|g| ((g.frame, g.object), g.bbox)).collect();
    m.labels
        .iter()
        .filter_map(|l| {
            let o = l.object?;
            let ious: Vec<f64> = items
                .iter()
                .filter(|it| it.label == l.label)
                .filter_map(|it| boxes.get(&(it.frame, o)).map(|b| b.iou(&it.bbox) as f64))
                .collect();
            let mean = ious.iter().sum::<f64>() / ious.len().max(1) as f64;
            Some((l.label, o, ious.len(), mean))
        })
        .collect()
}

/// 0/0 counts as 1: nothing claimed is nothing wrong, nothing to find is nothing missed.
fn ratio(a: usize, b: usize) -> f64 {
    if b == 0 { 1.0 } else { a as f64 / b as f64 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::primitives::Mask;

    fn item(frame: u32, label: u32, b: BBox) -> DatasetItem {
        DatasetItem {
            frame,
            label,
            bbox: b,
            mask: Mask::new(1, 1).to_coco(),
            support: 1,
            score: 1.0,
        }
    }

    fn gt(frame: u32, object: u32, b: BBox, manipulated: bool) -> GtBox {
        GtBox {
            frame,
            object,
            bbox: b,
            visible_fraction: 1.0,
            manipulated,
        }
    }

    #[test]
    fn counts_precision_recall_purity_and_identity() {
        let a = BBox::new(0.0, 0.0, 10.0, 10.0);
        let b = BBox::new(50.0, 50.0, 60.0, 60.0);
        let d = BBox::new(100.0, 0.0, 110.0, 10.0);
        let gts: Vec<GtBox> = (0..4)
            .flat_map(|f| [gt(f, 0, a, true), gt(f, 1, b, true), gt(f, 7, d, false)])
            .collect();
        let mut items: Vec<DatasetItem> = (0..4).map(|f| item(f, 0, a)).collect();
        items.push(item(0, 1, b));
        items.push(item(1, 1, b.translate(8.0, 0.0))); // wrong box, still nearest b
        items.push(item(2, 2, d)); // a label on the distractor
        let m = evaluate(&items, &gts, &MetricParams::default());
        assert_eq!(m.items, 7);
        assert!((m.precision - 6.0 / 7.0).abs() < 1e-9, "{}", m.precision);
        assert!((m.recall - 5.0 / 8.0).abs() < 1e-9, "{}", m.recall);
        assert_eq!(m.found_once, 2);
        assert_eq!(m.distractor_labels, vec![2]);
        assert!(!m.meets_bar());
        assert!((m.purity - 1.0).abs() < 1e-9);
    }

    #[test]
    fn annotation_maps_source_frames_and_scales_boxes() {
        let ann = BoxAnnotation {
            format: crate::sodc::seed::score::BOX_ANNOTATION_FORMAT.into(),
            video: "clip.mp4".into(),
            video_sha256: String::new(),
            width: 1280,
            height: 720,
            method: "test".into(),
            objects: vec!["kettle".into(), "mug".into()],
            frames: [0u32, 12, 13]
                .into_iter()
                .map(|frame| crate::sodc::seed::score::AnnotatedFrame {
                    frame,
                    boxes: [("mug".to_string(), [640.0, 360.0, 1280.0, 720.0])].into(),
                    held: None,
                })
                .collect(),
        };
        // Read at 10 of 24 fps: source frames 0, 2, 5, 7, 10, 12, 14, …; 13 was not read.
        let sampling = Sampling {
            fps: Some(10.0),
            max_side: Some(640),
            source_frames: vec![0, 2, 5, 7, 10, 12, 14],
            source_size: [1280, 720],
        };
        let g = annotation_gt(&ann, Some(&sampling), (640, 360));
        assert_eq!(g.len(), 2);
        assert_eq!((g[0].frame, g[1].frame), (0, 5));
        assert_eq!(g[1].object, 1);
        assert_eq!(g[1].bbox, BBox::new(320.0, 180.0, 640.0, 360.0));
        // A dataset box at half the IoU on one frame, exact on the other: mean 0.75.
        let items = vec![
            item(0, 0, BBox::new(320.0, 180.0, 640.0, 360.0)),
            item(5, 0, BBox::new(320.0, 180.0, 480.0, 360.0)),
        ];
        let m = evaluate(&items, &g, &MetricParams::default());
        assert_eq!(label_box_iou(&items, &g, &m), vec![(0, 1, 2, 0.75)]);
        // Without sampling the annotation's own frame numbers are the dataset's.
        let g = annotation_gt(&ann, None, (1280, 720));
        assert_eq!(
            g.iter().map(|g| g.frame).collect::<Vec<_>>(),
            vec![0, 12, 13]
        );
    }
}
