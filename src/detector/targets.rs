//! Training targets: anchor and RoI matching, balanced sampling, and the four Faster R-CNN losses
//! for one batch.

use anyhow::Result;
use candle_core::{Device, Tensor};
use rand::Rng;
use rand::seq::index::sample;

use super::boxes::{BoxCoder, Match, match_boxes};
use super::infer::{AnchorCache, input_tensors, propose, to_vec};
use super::model::{Head, NeckInput, bce_with_logits, cross_entropy, smooth_l1_sum};
use super::roi_align::Roi;
use crate::primitives::BBox;

/// torchvision's smooth-L1 `beta` for both box losses.
pub const SMOOTH_L1_BETA: f64 = 1.0 / 9.0;

/// One image of a training batch: its neck input and ground truth (`labels` index classes).
pub struct TrainSample<'a> {
    pub input: &'a NeckInput,
    pub boxes: &'a [BBox],
    pub labels: &'a [usize],
}

/// Loss terms of one step (already reduced), and the total that is back-propagated.
pub struct Losses {
    pub total: Tensor,
    pub rpn_objectness: f32,
    pub rpn_box: f32,
    pub roi_class: f32,
    pub roi_box: f32,
}

/// Up to `batch · fraction` positives and the rest negatives, drawn without replacement
/// (torchvision's `BalancedPositiveNegativeSampler`). Returns (positive, negative) indices.
pub fn balanced_sample(
    matches: &[Match],
    batch: usize,
    fraction: f32,
    rng: &mut impl Rng,
) -> (Vec<usize>, Vec<usize>) {
    let pos: Vec<usize> = (0..matches.len())
        .filter(|&i| matches!(matches[i], Match::Foreground(_)))
        .collect();
    let neg: Vec<usize> = (0..matches.len())
        .filter(|&i| matches[i] == Match::Background)
        .collect();
    let n_pos = pos.len().min((batch as f32 * fraction) as usize);
    let n_neg = neg.len().min(batch - n_pos);
    let pick = |v: &[usize], k: usize, rng: &mut dyn rand::RngCore| -> Vec<usize> {
        sample(rng, v.len(), k).into_iter().map(|i| v[i]).collect()
    };
    (pick(&pos, n_pos, rng), pick(&neg, n_neg, rng))
}

fn u32_tensor(v: &[usize]) -> candle_core::Result<Tensor> {
    let v: Vec<u32> = v.iter().map(|&i| i as u32).collect();
    Tensor::from_vec(v.clone(), v.len(), &Device::Cpu)
}

fn rows_tensor(rows: &[[f32; 4]]) -> candle_core::Result<Tensor> {
    let flat: Vec<f32> = rows.iter().flatten().copied().collect();
    Tensor::from_vec(flat, (rows.len(), 4), &Device::Cpu)
}

/// Forward pass and losses for a batch, as torchvision's `GeneralizedRCNN` in training mode:
/// losses are averaged over all sampled anchors / RoIs of the batch, box losses summed over
/// positives and divided by the same count.
pub fn batch_losses(
    head: &Head,
    anchors: &AnchorCache,
    batch: &[TrainSample<'_>],
    rng: &mut impl Rng,
) -> Result<Losses> {
    let c = &head.config;
    let mut obj_logits = Vec::new();
    let mut obj_labels: Vec<f32> = Vec::new();
    let mut rpn_pred = Vec::new();
    let mut rpn_tgt: Vec<[f32; 4]> = Vec::new();
    let mut pooled = Vec::new();
    let mut roi_labels: Vec<u32> = Vec::new();
    let mut roi_pos_index: Vec<usize> = Vec::new();
    let mut roi_tgt: Vec<[f32; 4]> = Vec::new();
    let k1 = c.num_classes + 1;
    for s in batch {
        let (x4, x5) = input_tensors(head, s.input)?;
        let out = head.rpn_forward(&x4, x5.as_ref(), s.input.h4, s.input.w4)?;
        let grid = anchors.get(&c.anchors, c.stride, s.input.h4, s.input.w4)?;

        // RPN targets.
        let m = match_boxes(&grid, s.boxes, c.rpn.fg_iou, c.rpn.bg_iou, true);
        let (pos, neg) = balanced_sample(&m, c.rpn.batch_per_image, c.rpn.positive_fraction, rng);
        let sampled: Vec<usize> = pos.iter().chain(neg.iter()).copied().collect();
        if !sampled.is_empty() {
            obj_logits.push(out.objectness.index_select(&u32_tensor(&sampled)?, 0)?);
            obj_labels.extend(pos.iter().map(|_| 1.0).chain(neg.iter().map(|_| 0.0)));
        }
        if !pos.is_empty() {
            rpn_pred.push(out.deltas.index_select(&u32_tensor(&pos)?, 0)?);
            for &i in &pos {
                if let Match::Foreground(g) = m[i] {
                    rpn_tgt.push(BoxCoder::RPN.encode(&s.boxes[g], &grid[i]));
                }
            }
        }

        // Proposals (no gradient) plus the ground truth, as torchvision does in training.
        let mut props = propose(
            &to_vec(&out.objectness)?,
            &to_vec(&out.deltas)?,
            &grid,
            s.input.image_size,
            c.rpn.pre_nms_train,
            c.rpn.post_nms_train,
            c.rpn.nms,
            c.rpn.min_size,
        );
        props.extend_from_slice(s.boxes);
        let m = match_boxes(&props, s.boxes, c.roi_head.fg_iou, c.roi_head.bg_iou, false);
        let (pos, neg) = balanced_sample(
            &m,
            c.roi_head.batch_per_image,
            c.roi_head.positive_fraction,
            rng,
        );
        let mut rois = Vec::with_capacity(pos.len() + neg.len());
        for &i in &pos {
            if let Match::Foreground(g) = m[i] {
                let cls = s.labels[g] + 1;
                roi_pos_index.push((roi_labels.len()) * 4 * k1 + 4 * cls);
                roi_labels.push(cls as u32);
                roi_tgt.push(BoxCoder::ROI.encode(&s.boxes[g], &props[i]));
                rois.push(props[i]);
            }
        }
        for &i in &neg {
            roi_labels.push(0);
            rois.push(props[i]);
        }
        if !rois.is_empty() {
            let rois: Vec<Roi> = rois.iter().map(|b| Roi::from_box(0, b)).collect();
            pooled.push(head.pool(&out.features, &rois)?);
        }
    }

    let zero = Tensor::zeros((), candle_core::DType::F32, &Device::Cpu)?;
    let rpn_obj = if obj_logits.is_empty() {
        zero.clone()
    } else {
        let logits = Tensor::cat(&obj_logits, 0)?;
        let n = obj_labels.len();
        bce_with_logits(&logits, &Tensor::from_vec(obj_labels, n, &Device::Cpu)?)?
    };
    let n_anchor_samples = obj_logits
        .iter()
        .map(|t| t.dim(0).unwrap_or(0))
        .sum::<usize>();
    let rpn_box = if rpn_pred.is_empty() {
        zero.clone()
    } else {
        let pred = Tensor::cat(&rpn_pred, 0)?;
        (smooth_l1_sum(&pred, &rows_tensor(&rpn_tgt)?, SMOOTH_L1_BETA)?
            / n_anchor_samples.max(1) as f64)?
    };
    let (roi_cls, roi_box) = if pooled.is_empty() {
        (zero.clone(), zero.clone())
    } else {
        let pooled = Tensor::cat(&pooled, 0)?;
        let (cls, deltas) = head.box_head(&pooled)?;
        let n = roi_labels.len();
        let labels = Tensor::from_vec(roi_labels, n, &Device::Cpu)?;
        let cls_loss = cross_entropy(&cls, &labels)?;
        let box_loss = if roi_pos_index.is_empty() {
            zero.clone()
        } else {
            let idx: Vec<usize> = roi_pos_index.iter().flat_map(|&o| o..o + 4).collect();
            let picked = deltas
                .flatten_all()?
                .index_select(&u32_tensor(&idx)?, 0)?
                .reshape((roi_pos_index.len(), 4))?;
            (smooth_l1_sum(&picked, &rows_tensor(&roi_tgt)?, SMOOTH_L1_BETA)? / n as f64)?
        };
        (cls_loss, box_loss)
    };
    let total = (((&rpn_obj + &rpn_box)? + &roi_cls)? + &roi_box)?;
    let scalar = |t: &Tensor| -> Result<f32> { Ok(t.to_scalar::<f32>()?) };
    Ok(Losses {
        rpn_objectness: scalar(&rpn_obj)?,
        rpn_box: scalar(&rpn_box)?,
        roi_class: scalar(&roi_cls)?,
        roi_box: scalar(&roi_box)?,
        total,
    })
}
