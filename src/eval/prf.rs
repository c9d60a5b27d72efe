//! Precision, recall and F1 at a score threshold, averaged over IoU thresholds.
//!
//! The definition (also in `docs/eval.md`), for each IoU threshold `t` of the COCO grid
//! (0.50, 0.55, …, 0.95 as `np.linspace` makes them):
//! 1. per image and per category, keep the detections with `score >= score_threshold` and visit
//!    them by descending score (ties in input order);
//! 2. each one is matched to the not-yet-matched, non-crowd GT box with the highest IoU, if that
//!    IoU is `>= t` (IoU ties go to the GT listed first): a true positive;
//! 3. an unmatched detection whose crowd-IoU (intersection / detection area) with a crowd GT is
//!    `>= t` is ignored; every other unmatched detection is a false positive;
//! 4. non-crowd GT left unmatched are false negatives; crowd GT never count.
//!
//! TP, FP and FN are summed over the whole dataset (all images and categories), then
//! `P_t = TP/(TP+FP)`, `R_t = TP/(TP+FN)`, `F1_t = 2·P_t·R_t/(P_t+R_t)`, each defined as 0 when
//! its denominator is 0 (no detections, no GT, or P = R = 0). The reported P, R and F1 are the
//! plain means of `P_t`, `R_t`, `F1_t` over the thresholds (so F1 is not recomputed from the
//! mean P and R). There is no per-image detection cap, unlike COCO's `maxDets`.

use serde::Serialize;

use super::cocoeval::Params;
use crate::coco::CocoAnnotation;

/// TP/FP/FN per IoU threshold.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PrfCounts {
    pub tp: Vec<u64>,
    pub fp: Vec<u64>,
    pub fn_: Vec<u64>,
}

impl PrfCounts {
    pub fn new(n_thresholds: usize) -> Self {
        Self {
            tp: vec![0; n_thresholds],
            fp: vec![0; n_thresholds],
            fn_: vec![0; n_thresholds],
        }
    }

    pub fn add(&mut self, o: &PrfCounts) {
        for (a, b) in [
            (&mut self.tp, &o.tp),
            (&mut self.fp, &o.fp),
            (&mut self.fn_, &o.fn_),
        ] {
            a.iter_mut().zip(b).for_each(|(x, y)| *x += y);
        }
    }
}

/// P/R/F1 at one IoU threshold.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PrfAtIou {
    pub iou: f64,
    pub tp: u64,
    pub fp: u64,
    #[serde(rename = "fn")]
    pub fn_: u64,
    pub precision: f64,
    pub recall: f64,
    pub f1: f64,
}

/// The paper's P/R/F1: means over the IoU thresholds of the per-threshold values.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Prf {
    pub score_threshold: f64,
    pub precision: f64,
    pub recall: f64,
    pub f1: f64,
    #[serde(rename = "prf_per_iou")]
    pub per_iou: Vec<PrfAtIou>,
}

fn ratio(num: u64, den: u64) -> f64 {
    if den == 0 {
        0.0
    } else {
        num as f64 / den as f64
    }
}

pub fn prf_from_counts(c: &PrfCounts, params: &Params) -> Prf {
    let per_iou: Vec<PrfAtIou> = params
        .iou_thrs
        .iter()
        .enumerate()
        .map(|(t, &iou)| {
            let (tp, fp, fn_) = (c.tp[t], c.fp[t], c.fn_[t]);
            let precision = ratio(tp, tp + fp);
            let recall = ratio(tp, tp + fn_);
            let f1 = if precision + recall == 0.0 {
                0.0
            } else {
                2.0 * precision * recall / (precision + recall)
            };
            PrfAtIou {
                iou,
                tp,
                fp,
                fn_,
                precision,
                recall,
                f1,
            }
        })
        .collect();
    let n = per_iou.len().max(1) as f64;
    Prf {
        score_threshold: params.score_threshold,
        precision: per_iou.iter().map(|p| p.precision).sum::<f64>() / n,
        recall: per_iou.iter().map(|p| p.recall).sum::<f64>() / n,
        f1: per_iou.iter().map(|p| p.f1).sum::<f64>() / n,
        per_iou,
    }
}

/// Count one (image, category) cell. `ious` is row-major `[detection][gt]` over detections in
/// descending score order (the first `n_dets` are those above the score threshold); crowd
/// columns hold the crowd IoU. `matched` is scratch.
pub(crate) fn count_cell(
    gts: &[&CocoAnnotation],
    ious: &[f64],
    n_dets: usize,
    iou_thrs: &[f64],
    matched: &mut Vec<bool>,
    counts: &mut PrfCounts,
) {
    let n_g = gts.len();
    let n_regular = gts.iter().filter(|g| g.iscrowd == 0).count() as u64;
    for (t, &thr) in iou_thrs.iter().enumerate() {
        matched.clear();
        matched.resize(n_g, false);
        let (mut tp, mut fp) = (0u64, 0u64);
        for di in 0..n_dets {
            let row = &ious[di * n_g..(di + 1) * n_g];
            let mut best: Option<usize> = None;
            for (j, g) in gts.iter().enumerate() {
                if g.iscrowd == 1 || matched[j] || row[j] < thr {
                    continue;
                }
                if best.is_none_or(|b| row[j] > row[b]) {
                    best = Some(j);
                }
            }
            if let Some(b) = best {
                matched[b] = true;
                tp += 1;
            } else if !gts
                .iter()
                .zip(row)
                .any(|(g, iou)| g.iscrowd == 1 && *iou >= thr)
            {
                fp += 1;
            }
        }
        counts.tp[t] += tp;
        counts.fp[t] += fp;
        counts.fn_[t] += n_regular - tp;
    }
}
