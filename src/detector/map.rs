//! A compact COCO-style box mAP for per-epoch validation (101-point interpolation, greedy
//! matching in score order, at most 100 detections per image, all areas).
//!
//! Self-contained so that training does not depend on the evaluation module; reported metrics
//! come from `showtell eval`, which reproduces pycocotools exactly.

use crate::primitives::BBox;

/// Ground truth and detections of one image; classes are detector class indices.
pub struct ImageEval<'a> {
    pub gt_boxes: &'a [BBox],
    pub gt_labels: &'a [usize],
    /// (class, score, box)
    pub detections: &'a [(usize, f32, BBox)],
}

/// Mean AP at IoU `.5` and averaged over `.5:.05:.95`, over classes that have ground truth.
/// `None` when no image has any ground truth.
pub fn mean_ap(images: &[ImageEval<'_>], num_classes: usize) -> Option<(f32, f32)> {
    let thresholds: Vec<f32> = (0..10).map(|i| 0.5 + 0.05 * i as f32).collect();
    let mut ap50 = Vec::new();
    let mut ap_all = Vec::new();
    for c in 0..num_classes {
        let n_gt: usize = images
            .iter()
            .map(|im| im.gt_labels.iter().filter(|&&l| l == c).count())
            .sum();
        if n_gt == 0 {
            continue;
        }
        let per_t: Vec<f32> = thresholds
            .iter()
            .map(|&t| class_ap(images, c, t, n_gt))
            .collect();
        ap50.push(per_t[0]);
        ap_all.push(per_t.iter().sum::<f32>() / per_t.len() as f32);
    }
    if ap50.is_empty() {
        return None;
    }
    let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
    Some((mean(&ap50), mean(&ap_all)))
}

fn class_ap(images: &[ImageEval<'_>], class: usize, iou_t: f32, n_gt: usize) -> f32 {
    // (score, is_true_positive) over all images.
    let mut marks: Vec<(f32, bool)> = Vec::new();
    for im in images {
        let gts: Vec<&BBox> = im
            .gt_boxes
            .iter()
            .zip(im.gt_labels)
            .filter(|&(_, &l)| l == class)
            .map(|(b, _)| b)
            .collect();
        let mut dets: Vec<&(usize, f32, BBox)> =
            im.detections.iter().filter(|d| d.0 == class).collect();
        dets.sort_by(|a, b| b.1.total_cmp(&a.1));
        dets.truncate(100);
        let mut used = vec![false; gts.len()];
        for d in dets {
            let mut best = (None, iou_t.min(1.0 - 1e-10));
            for (g, gb) in gts.iter().enumerate() {
                if used[g] {
                    continue;
                }
                let iou = d.2.iou(gb);
                if iou >= best.1 {
                    best = (Some(g), iou);
                }
            }
            if let Some(g) = best.0 {
                used[g] = true;
            }
            marks.push((d.1, best.0.is_some()));
        }
    }
    marks.sort_by(|a, b| b.0.total_cmp(&a.0));
    let (mut tp, mut fp) = (0f32, 0f32);
    let mut recall = Vec::with_capacity(marks.len());
    let mut precision = Vec::with_capacity(marks.len());
    for &(_, t) in &marks {
        if t {
            tp += 1.0;
        } else {
            fp += 1.0;
        }
        recall.push(tp / n_gt as f32);
        precision.push(tp / (tp + fp));
    }
    for i in (1..precision.len()).rev() {
        precision[i - 1] = precision[i - 1].max(precision[i]);
    }
    let mut sum = 0.0;
    for k in 0..=100 {
        let r = k as f32 / 100.0;
        let idx = recall.partition_point(|&x| x < r);
        if idx < precision.len() {
            sum += precision[idx];
        }
    }
    sum / 101.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn perfect_half_and_missing() {
        let gt = [
            BBox::new(0.0, 0.0, 10.0, 10.0),
            BBox::new(20.0, 20.0, 30.0, 30.0),
        ];
        let labels = [0, 0];
        let perfect = [(0, 0.9, gt[0]), (0, 0.8, gt[1])];
        let im = ImageEval {
            gt_boxes: &gt,
            gt_labels: &labels,
            detections: &perfect,
        };
        assert_eq!(mean_ap(&[im], 2), Some((1.0, 1.0)));
        // One hit, ranked first: recall reaches 0.5 at precision 1 → 51 of 101 points.
        let half = [(0, 0.9, gt[0]), (0, 0.8, BBox::new(50.0, 50.0, 60.0, 60.0))];
        let im = ImageEval {
            gt_boxes: &gt,
            gt_labels: &labels,
            detections: &half,
        };
        let (ap50, _) = mean_ap(&[im], 1).unwrap();
        assert!((ap50 - 51.0 / 101.0).abs() < 1e-6, "{ap50}");
        let none: [(usize, f32, BBox); 0] = [];
        let im = ImageEval {
            gt_boxes: &[],
            gt_labels: &[],
            detections: &none,
        };
        assert_eq!(mean_ap(&[im], 1), None);
    }
}
