//! Box coding, matching and non-maximum suppression with torchvision's exact conventions.
//!
//! Boxes here are [`BBox`] (xyxy, continuous pixel coordinates, no legacy `+1`), which is what
//! torchvision's detection code uses, so fixtures from `torchvision.ops` compare directly.

use crate::primitives::BBox;

/// torchvision's `math.log(1000 / 16)`: the largest width/height delta the decoder applies, so a
/// wild regression cannot overflow `exp`.
pub const BBOX_XFORM_CLIP: f32 = 4.135_166_6;

/// Faster R-CNN box parameterisation (centre offsets in box units, log size ratios), scaled by
/// per-coordinate weights: (1, 1, 1, 1) for the RPN and (10, 10, 5, 5) for the RoI head, as in
/// torchvision, so that both losses have comparable magnitude.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BoxCoder {
    pub weights: [f32; 4],
}

impl BoxCoder {
    pub const RPN: BoxCoder = BoxCoder {
        weights: [1.0, 1.0, 1.0, 1.0],
    };
    pub const ROI: BoxCoder = BoxCoder {
        weights: [10.0, 10.0, 5.0, 5.0],
    };

    /// Deltas that move `reference` onto `target`.
    pub fn encode(&self, target: &BBox, reference: &BBox) -> [f32; 4] {
        let [wx, wy, ww, wh] = self.weights;
        let ew = reference.x1 - reference.x0;
        let eh = reference.y1 - reference.y0;
        let ex = reference.x0 + 0.5 * ew;
        let ey = reference.y0 + 0.5 * eh;
        let gw = target.x1 - target.x0;
        let gh = target.y1 - target.y0;
        let gx = target.x0 + 0.5 * gw;
        let gy = target.y0 + 0.5 * gh;
        [
            wx * (gx - ex) / ew,
            wy * (gy - ey) / eh,
            ww * (gw / ew).ln(),
            wh * (gh / eh).ln(),
        ]
    }

    /// The box that `deltas` make of `reference` (size deltas clamped at [`BBOX_XFORM_CLIP`]).
    pub fn decode(&self, deltas: &[f32; 4], reference: &BBox) -> BBox {
        let [wx, wy, ww, wh] = self.weights;
        let w = reference.x1 - reference.x0;
        let h = reference.y1 - reference.y0;
        let cx = reference.x0 + 0.5 * w;
        let cy = reference.y0 + 0.5 * h;
        let dx = deltas[0] / wx;
        let dy = deltas[1] / wy;
        let dw = (deltas[2] / ww).min(BBOX_XFORM_CLIP);
        let dh = (deltas[3] / wh).min(BBOX_XFORM_CLIP);
        let pcx = dx * w + cx;
        let pcy = dy * h + cy;
        let pw = dw.exp() * w;
        let ph = dh.exp() * h;
        BBox::new(
            pcx - 0.5 * pw,
            pcy - 0.5 * ph,
            pcx + 0.5 * pw,
            pcy + 0.5 * ph,
        )
    }
}

/// IoU of every box in `a` (rows) with every box in `b` (columns), row-major `a.len() × b.len()`.
pub fn iou_matrix(a: &[BBox], b: &[BBox]) -> Vec<f32> {
    let mut out = Vec::with_capacity(a.len() * b.len());
    for x in a {
        for y in b {
            out.push(x.iou(y));
        }
    }
    out
}

/// Greedy NMS as `torchvision.ops.nms`: indices of kept boxes, highest score first; a box is
/// dropped when its IoU with a kept box is strictly above `iou_threshold`. Equal scores keep
/// index order (torchvision sorts stably).
pub fn nms(boxes: &[BBox], scores: &[f32], iou_threshold: f32) -> Vec<usize> {
    let mut order: Vec<usize> = (0..boxes.len().min(scores.len())).collect();
    order.sort_by(|&i, &j| scores[j].total_cmp(&scores[i]));
    nms_sorted(boxes, &order, iou_threshold, usize::MAX)
}

/// NMS over candidates already in decreasing score order, stopping once `max_keep` boxes are
/// kept: later candidates cannot change which boxes come first, so the result equals the
/// first `max_keep` of a full NMS, at a fraction of its O(kept · n) cost.
pub fn nms_sorted(
    boxes: &[BBox],
    order: &[usize],
    iou_threshold: f32,
    max_keep: usize,
) -> Vec<usize> {
    let areas: Vec<f32> = order.iter().map(|&i| area(&boxes[i])).collect();
    let mut suppressed = vec![false; order.len()];
    let mut keep = Vec::new();
    for a in 0..order.len() {
        if keep.len() >= max_keep {
            break;
        }
        if suppressed[a] {
            continue;
        }
        let bi = &boxes[order[a]];
        keep.push(order[a]);
        for b in a + 1..order.len() {
            if suppressed[b] {
                continue;
            }
            let inter = bi.intersection(&boxes[order[b]]);
            // NaN for two empty boxes, like torchvision: never above the threshold.
            let iou = inter / (areas[a] + areas[b] - inter);
            if iou > iou_threshold {
                suppressed[b] = true;
            }
        }
    }
    keep
}

/// Signed area as torchvision computes it (no clamp), so degenerate boxes behave the same.
fn area(b: &BBox) -> f32 {
    (b.x1 - b.x0) * (b.y1 - b.y0)
}

/// Per-class NMS as `torchvision.ops.batched_nms`: boxes of different `classes` never suppress
/// each other; the result is in decreasing score order.
pub fn batched_nms(
    boxes: &[BBox],
    scores: &[f32],
    classes: &[usize],
    iou_threshold: f32,
) -> Vec<usize> {
    let n = boxes.len().min(scores.len()).min(classes.len());
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&i, &j| scores[j].total_cmp(&scores[i]));
    let n_classes = classes[..n].iter().copied().max().map_or(0, |m| m + 1);
    let mut per_class: Vec<Vec<usize>> = vec![Vec::new(); n_classes];
    for &i in &order {
        per_class[classes[i]].push(i);
    }
    let mut keep: Vec<usize> = per_class
        .iter()
        .flat_map(|idx| nms_sorted(boxes, idx, iou_threshold, usize::MAX))
        .collect();
    keep.sort_by(|&i, &j| scores[j].total_cmp(&scores[i]).then(i.cmp(&j)));
    keep
}

/// Result of matching predictions (anchors or proposals) to ground truth.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Match {
    /// Matched to the ground-truth box with this index.
    Foreground(usize),
    Background,
    /// Between the thresholds: contributes to no loss.
    Ignore,
}

/// torchvision's `Matcher`: IoU ≥ `fg` is foreground, < `bg` background, otherwise ignored;
/// with `allow_low_quality`, each ground truth's best prediction(s) (ties included) are also
/// foreground, so that every object gets at least one positive anchor.
pub fn match_boxes(
    preds: &[BBox],
    gts: &[BBox],
    fg: f32,
    bg: f32,
    allow_low_quality: bool,
) -> Vec<Match> {
    if gts.is_empty() {
        return vec![Match::Background; preds.len()];
    }
    let g = gts.len();
    let iou = iou_matrix(preds, gts);
    let mut out = Vec::with_capacity(preds.len());
    for p in 0..preds.len() {
        let row = &iou[p * g..(p + 1) * g];
        let (best, v) = argmax(row);
        out.push(if v >= fg {
            Match::Foreground(best)
        } else if v < bg {
            Match::Background
        } else {
            Match::Ignore
        });
    }
    if allow_low_quality {
        for j in 0..g {
            let best = (0..preds.len())
                .map(|p| iou[p * g + j])
                .fold(f32::NEG_INFINITY, f32::max);
            if best <= 0.0 {
                continue;
            }
            for (p, m) in out.iter_mut().enumerate() {
                if iou[p * g + j] == best {
                    // torchvision re-assigns the prediction's own best match, not `j`.
                    *m = Match::Foreground(argmax(&iou[p * g..(p + 1) * g]).0);
                }
            }
        }
    }
    out
}

/// Index and value of the first maximum (torch's `max` returns the first).
fn argmax(row: &[f32]) -> (usize, f32) {
    let mut best = (0, f32::NEG_INFINITY);
    for (i, &v) in row.iter().enumerate() {
        if v > best.1 {
            best = (i, v);
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn encode_decode_round_trip() {
        let a = BBox::new(10.0, 20.0, 50.0, 80.0);
        let g = BBox::new(14.0, 11.0, 70.0, 75.0);
        for coder in [BoxCoder::RPN, BoxCoder::ROI] {
            let d = coder.encode(&g, &a);
            let back = coder.decode(&d, &a);
            for (x, y) in [
                (back.x0, g.x0),
                (back.y0, g.y0),
                (back.x1, g.x1),
                (back.y1, g.y1),
            ] {
                assert!((x - y).abs() < 1e-4, "{back:?} vs {g:?}");
            }
        }
        assert_eq!(BoxCoder::RPN.encode(&a, &a), [0.0; 4]);
    }

    #[test]
    fn matcher_thresholds_and_low_quality() {
        let gts = [BBox::new(0.0, 0.0, 10.0, 10.0)];
        let preds = [
            BBox::new(0.0, 0.0, 10.0, 9.0),    // 0.9
            BBox::new(0.0, 0.0, 10.0, 5.0),    // 0.5 → ignore
            BBox::new(50.0, 50.0, 60.0, 60.0), // 0 → background
        ];
        let m = match_boxes(&preds, &gts, 0.7, 0.3, false);
        assert_eq!(m, [Match::Foreground(0), Match::Ignore, Match::Background]);
        let low = [
            BBox::new(0.0, 0.0, 10.0, 5.0),
            BBox::new(0.0, 0.0, 10.0, 2.0),
        ];
        let m = match_boxes(&low, &gts, 0.7, 0.3, true);
        assert_eq!(m, [Match::Foreground(0), Match::Background]);
        assert_eq!(
            match_boxes(&low, &[], 0.7, 0.3, true),
            [Match::Background; 2]
        );
    }
}
