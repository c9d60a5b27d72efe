//! Inference on neck inputs: proposals, RoI head, per-class NMS; shared by `Detector` and the
//! per-epoch validation so both measure exactly the same thing.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Result, anyhow};
use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};

use super::anchors::AnchorSpec;
use super::boxes::{BoxCoder, batched_nms, nms_sorted};
use super::model::{Head, NeckInput};
use super::roi_align::Roi;
use crate::primitives::BBox;

/// Post-processing knobs a caller may change per model load.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct InferParams {
    /// Keep class scores strictly above this.
    pub score_thresh: f32,
    /// Per-class NMS IoU threshold.
    pub nms: f32,
    pub max_detections: usize,
    pub pre_nms_proposals: usize,
    pub post_nms_proposals: usize,
}

impl InferParams {
    pub fn from_head(head: &Head) -> Self {
        let c = &head.config;
        Self {
            score_thresh: c.roi_head.score_thresh,
            nms: c.roi_head.nms,
            max_detections: c.roi_head.detections_per_image,
            pre_nms_proposals: c.rpn.pre_nms_test,
            post_nms_proposals: c.rpn.post_nms_test,
        }
    }
}

/// A detection before class ids are mapped to dataset categories.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RawDetection {
    /// Index into the model's classes (0 = first grasped object; background excluded).
    pub class: usize,
    pub score: f32,
    pub bbox: BBox,
}

/// Wall time of each inference stage (backbone is filled in by the caller that ran it).
#[derive(Clone, Copy, Debug, Default)]
pub struct StageTimes {
    pub backbone: Duration,
    /// Neck + RPN head (the dense part).
    pub rpn: Duration,
    /// Anchor decoding, top-k and proposal NMS.
    pub proposals: Duration,
    /// RoIAlign + box head.
    pub roi_head: Duration,
    /// Box decoding and per-class NMS.
    pub postprocess: Duration,
}

/// (stride, rows, columns) of a feature map.
type GridKey = (usize, usize, usize);

/// Anchor grids per feature-map size, computed once.
#[derive(Default)]
pub struct AnchorCache {
    grids: Mutex<HashMap<GridKey, Arc<Vec<BBox>>>>,
}

impl AnchorCache {
    pub fn get(
        &self,
        spec: &AnchorSpec,
        stride: usize,
        h4: usize,
        w4: usize,
    ) -> Result<Arc<Vec<BBox>>> {
        let mut g = self
            .grids
            .lock()
            .map_err(|_| anyhow!("anchor cache poisoned"))?;
        if g.len() > 16 {
            g.clear();
        }
        Ok(g.entry((stride, h4, w4))
            .or_insert_with(|| Arc::new(spec.grid(h4 * stride, w4 * stride, h4, w4)))
            .clone())
    }
}

/// Region proposals from RPN outputs, torchvision's `filter_proposals` for one level: top
/// `pre_nms` by objectness, decode, clip to the image, drop tiny boxes, NMS, keep `post_nms`.
#[allow(clippy::too_many_arguments)]
pub fn propose(
    objectness: &[f32],
    deltas: &[f32],
    anchors: &[BBox],
    image_size: (u32, u32),
    pre_nms: usize,
    post_nms: usize,
    nms_iou: f32,
    min_size: f32,
) -> Vec<BBox> {
    let n = objectness.len().min(anchors.len()).min(deltas.len() / 4);
    let mut order: Vec<usize> = (0..n).collect();
    let k = pre_nms.min(n);
    if k < n && k > 0 {
        order.select_nth_unstable_by(k - 1, |&i, &j| objectness[j].total_cmp(&objectness[i]));
        order.truncate(k);
    }
    order.sort_by(|&i, &j| objectness[j].total_cmp(&objectness[i]).then(i.cmp(&j)));
    let (w, h) = (image_size.0 as f32, image_size.1 as f32);
    let mut boxes = Vec::with_capacity(order.len());
    for &i in &order {
        let d = [
            deltas[4 * i],
            deltas[4 * i + 1],
            deltas[4 * i + 2],
            deltas[4 * i + 3],
        ];
        let b = BoxCoder::RPN.decode(&d, &anchors[i]).clamp(w, h);
        if b.x1 - b.x0 >= min_size && b.y1 - b.y0 >= min_size && objectness[i].is_finite() {
            boxes.push(b);
        }
    }
    // Candidates are already in decreasing score order.
    let order: Vec<usize> = (0..boxes.len()).collect();
    nms_sorted(&boxes, &order, nms_iou, post_nms)
        .into_iter()
        .map(|i| boxes[i])
        .collect()
}

/// Turn RoI-head outputs into detections: softmax, class-specific decoding, clip, score
/// threshold, small-box removal, per-class NMS, top `max_detections` (torchvision's
/// `postprocess_detections`).
pub fn postprocess(
    cls_logits: &[f32],
    box_deltas: &[f32],
    proposals: &[BBox],
    num_classes: usize,
    image_size: (u32, u32),
    params: &InferParams,
    min_size: f32,
) -> Vec<RawDetection> {
    let k1 = num_classes + 1;
    let (w, h) = (image_size.0 as f32, image_size.1 as f32);
    let mut cands = Vec::new();
    for (r, prop) in proposals.iter().enumerate() {
        let logits = &cls_logits[r * k1..(r + 1) * k1];
        let m = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let z: f32 = logits.iter().map(|v| (v - m).exp()).sum();
        for (c, &logit) in logits.iter().enumerate().skip(1) {
            let score = (logit - m).exp() / z;
            // NaN scores never pass.
            if score.is_nan() || score <= params.score_thresh {
                continue;
            }
            let o = r * 4 * k1 + 4 * c;
            let d = [
                box_deltas[o],
                box_deltas[o + 1],
                box_deltas[o + 2],
                box_deltas[o + 3],
            ];
            let b = BoxCoder::ROI.decode(&d, prop).clamp(w, h);
            if b.x1 - b.x0 >= min_size && b.y1 - b.y0 >= min_size {
                cands.push(RawDetection {
                    class: c - 1,
                    score,
                    bbox: b,
                });
            }
        }
    }
    let boxes: Vec<BBox> = cands.iter().map(|d| d.bbox).collect();
    let scores: Vec<f32> = cands.iter().map(|d| d.score).collect();
    let classes: Vec<usize> = cands.iter().map(|d| d.class).collect();
    batched_nms(&boxes, &scores, &classes, params.nms)
        .into_iter()
        .take(params.max_detections)
        .map(|i| cands[i])
        .collect()
}

/// Row-major f32 contents of a tensor.
pub fn to_vec(t: &Tensor) -> candle_core::Result<Vec<f32>> {
    t.flatten_all()?.to_vec1::<f32>()
}

/// Neck-input tensors `[h4·w4, C4']` and, for heads that read c5, `[h5·w5, C5]`.
pub fn input_tensors(
    head: &Head,
    input: &NeckInput,
) -> candle_core::Result<(Tensor, Option<Tensor>)> {
    let c = &head.config;
    let (h4, w4) = (input.h4, input.w4);
    let x4 = Tensor::from_slice(&input.x4, (h4 * w4, c.x4_channels()), &Device::Cpu)?;
    let x5 = if c.use_c5 {
        Some(Tensor::from_slice(
            &input.x5,
            ((h4 / 2) * (w4 / 2), c.c5_channels),
            &Device::Cpu,
        )?)
    } else {
        None
    };
    Ok((x4, x5))
}

/// Full head inference on one image's neck input.
pub fn detect_input(
    head: &Head,
    anchors: &AnchorCache,
    input: &NeckInput,
    params: &InferParams,
    times: &mut StageTimes,
) -> Result<Vec<RawDetection>> {
    let c = &head.config;
    let t0 = Instant::now();
    let (x4, x5) = input_tensors(head, input)?;
    let out = head.rpn_forward(&x4, x5.as_ref(), input.h4, input.w4)?;
    let obj = to_vec(&out.objectness)?;
    let del = to_vec(&out.deltas)?;
    let t1 = Instant::now();
    let grid = anchors.get(&c.anchors, c.stride, input.h4, input.w4)?;
    let proposals = propose(
        &obj,
        &del,
        &grid,
        input.image_size,
        params.pre_nms_proposals,
        params.post_nms_proposals,
        c.rpn.nms,
        c.rpn.min_size,
    );
    let t2 = Instant::now();
    times.rpn += t1 - t0;
    times.proposals += t2 - t1;
    if proposals.is_empty() {
        return Ok(Vec::new());
    }
    let rois: Vec<Roi> = proposals.iter().map(|b| Roi::from_box(0, b)).collect();
    let pooled = head.pool(&out.features, &rois)?;
    let (cls, boxes) = head.box_head(&pooled)?;
    let cls = to_vec(&cls)?;
    let boxes = to_vec(&boxes)?;
    let t3 = Instant::now();
    let dets = postprocess(
        &cls,
        &boxes,
        &proposals,
        c.num_classes,
        input.image_size,
        params,
        c.roi_head.min_size,
    );
    times.roi_head += t3 - t2;
    times.postprocess += t3.elapsed();
    Ok(dets)
}
