//! MediaPipe palm detector (full): SSD anchors, box/keypoint decoding, weighted NMS, and the
//! palm → hand region used by the landmark model — all as MediaPipe's calculators do
//! (`SsdAnchorsCalculator`, `TensorsToDetectionsCalculator`, `NonMaxSuppressionCalculator`
//! WEIGHTED, `DetectionsToRectsCalculator`, `RectTransformationCalculator`).

use std::path::Path;

use anyhow::{Context, Result, ensure};
use image::RgbImage;

use super::imgops::{self, Letterbox, RotatedRect};
use super::runtime::{self, Plan};
use super::{ModelId, ModelPaths};
use crate::primitives::BBox;

pub const INPUT: u32 = 192;
pub const NUM_ANCHORS: usize = 2016;
pub const NUM_KEYPOINTS: usize = 7;
const MIN_SCORE: f32 = 0.5;
const NMS_IOU: f32 = 0.3;
/// Palm box → hand region: 2.6× the palm, shifted half a palm towards the fingers.
const ROI_SCALE: f32 = 2.6;
const ROI_SHIFT_Y: f32 = -0.5;

/// An anchor centre in normalised model-input coordinates (palm anchors have unit size).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Anchor {
    pub x: f32,
    pub y: f32,
}

/// MediaPipe's SSD anchors for the 192×192 palm model: 4 layers with strides 8, 16, 16, 16,
/// 2 anchors per layer and location (aspect 1 + interpolated), layers of equal stride merged.
pub fn anchors() -> Vec<Anchor> {
    let strides = [8usize, 16, 16, 16];
    let mut out = Vec::with_capacity(NUM_ANCHORS);
    let mut layer = 0;
    while layer < strides.len() {
        let mut per_loc = 0;
        let mut last = layer;
        while last < strides.len() && strides[last] == strides[layer] {
            per_loc += 2;
            last += 1;
        }
        let fm = (INPUT as usize).div_ceil(strides[layer]);
        for y in 0..fm {
            for x in 0..fm {
                for _ in 0..per_loc {
                    out.push(Anchor {
                        x: (x as f32 + 0.5) / fm as f32,
                        y: (y as f32 + 0.5) / fm as f32,
                    });
                }
            }
        }
        layer = last;
    }
    out
}

/// A palm in image pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct Palm {
    pub bbox: BBox,
    /// 0 wrist centre, 1 index MCP, 2 middle MCP, 3 ring MCP, 4 pinky MCP, 5 thumb CMC, 6 thumb MCP.
    pub keypoints: [(f32, f32); NUM_KEYPOINTS],
    pub score: f32,
}

impl Palm {
    /// The square, rotated region the landmark model looks at (rotation from keypoint 0 → 2,
    /// hand pointing up in the crop).
    pub fn hand_roi(&self) -> RotatedRect {
        let (x0, y0) = self.keypoints[0];
        let (x1, y1) = self.keypoints[2];
        let rotation = normalize_angle(std::f32::consts::FRAC_PI_2 - (-(y1 - y0)).atan2(x1 - x0));
        let (cx, cy) = self.bbox.center();
        let (w, h) = (self.bbox.width(), self.bbox.height());
        let (s, c) = rotation.sin_cos();
        // RectTransformationCalculator with shift_x = 0, shift_y = -0.5, in pixels.
        let dx = -h * ROI_SHIFT_Y * s;
        let dy = h * ROI_SHIFT_Y * c;
        RotatedRect {
            cx: cx + dx,
            cy: cy + dy,
            size: w.max(h) * ROI_SCALE,
            rotation,
        }
    }
}

pub fn normalize_angle(a: f32) -> f32 {
    use std::f32::consts::PI;
    a - 2.0 * PI * ((a + PI) / (2.0 * PI)).floor()
}

/// A decoded candidate in normalised model-input coordinates: box (cx, cy, w, h), keypoints.
#[derive(Debug, Clone, PartialEq)]
struct Raw {
    coords: [f32; 4 + 2 * NUM_KEYPOINTS],
    score: f32,
}

impl Raw {
    fn bbox(&self) -> BBox {
        let [cx, cy, w, h] = [
            self.coords[0],
            self.coords[1],
            self.coords[2],
            self.coords[3],
        ];
        BBox::new(cx - w / 2.0, cy - h / 2.0, cx + w / 2.0, cy + h / 2.0)
    }
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// Decode raw outputs (`boxes`: 2016×18 pixel offsets, `scores`: 2016 logits).
fn decode(boxes: &[f32], scores: &[f32], anchors: &[Anchor], min_score: f32) -> Vec<Raw> {
    let s = INPUT as f32;
    let mut out = Vec::new();
    for (i, a) in anchors.iter().enumerate() {
        let score = sigmoid(scores[i].clamp(-100.0, 100.0));
        if score < min_score {
            continue;
        }
        let r = &boxes[i * 18..(i + 1) * 18];
        let mut coords = [0f32; 18];
        coords[0] = r[0] / s + a.x;
        coords[1] = r[1] / s + a.y;
        coords[2] = r[2] / s;
        coords[3] = r[3] / s;
        for k in 0..NUM_KEYPOINTS {
            coords[4 + 2 * k] = r[4 + 2 * k] / s + a.x;
            coords[5 + 2 * k] = r[5 + 2 * k] / s + a.y;
        }
        out.push(Raw { coords, score });
    }
    out
}

/// MediaPipe's weighted NMS: each cluster (IoU > `iou` with its best member) becomes the
/// score-weighted mean of its members, keeping the best score.
fn weighted_nms(mut cands: Vec<Raw>, iou: f32) -> Vec<Raw> {
    cands.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut out = Vec::new();
    while !cands.is_empty() {
        let top = cands[0].bbox();
        let (cluster, rest): (Vec<Raw>, Vec<Raw>) =
            cands.into_iter().partition(|c| c.bbox().iou(&top) > iou);
        cands = rest;
        // `cluster` holds at least the top candidate (IoU 1 with itself) unless its box is
        // degenerate; then keep it alone.
        let Some(first) = cluster.first() else {
            continue;
        };
        let total: f32 = cluster.iter().map(|c| c.score).sum();
        let mut coords = [0f32; 18];
        for c in &cluster {
            for (acc, v) in coords.iter_mut().zip(c.coords) {
                *acc += v * c.score / total;
            }
        }
        out.push(Raw {
            coords,
            score: first.score,
        });
    }
    out
}

pub struct PalmDetector {
    plan: Plan,
    anchors: Vec<Anchor>,
    pub min_score: f32,
}

impl PalmDetector {
    pub fn load(paths: &ModelPaths) -> Result<Self> {
        Self::from_file(&paths.onnx(ModelId::PalmDetection)?)
    }

    pub fn from_file(path: &Path) -> Result<Self> {
        let plan = runtime::load_onnx(path, &[&[1, INPUT as usize, INPUT as usize, 3]], None)?;
        Ok(Self {
            plan,
            anchors: anchors(),
            min_score: MIN_SCORE,
        })
    }

    /// Palms in `img`, best first.
    pub fn detect(&self, img: &RgbImage) -> Result<Vec<Palm>> {
        ensure!(img.width() > 0 && img.height() > 0, "empty image");
        let lb = Letterbox::new(img.width(), img.height(), INPUT);
        let input = imgops::nhwc(&lb.apply(img), |v| v as f32 / 255.0);
        let outs = runtime::run(&self.plan, vec![input])?;
        ensure!(
            outs.len() == 2,
            "palm model returned {} outputs",
            outs.len()
        );
        let boxes = runtime::floats(&outs[0])?;
        let scores = runtime::floats(&outs[1])?;
        ensure!(
            boxes.len() == NUM_ANCHORS * 18 && scores.len() == NUM_ANCHORS,
            "palm outputs of {} and {} values",
            boxes.len(),
            scores.len()
        );
        let raw = weighted_nms(
            decode(boxes, scores, &self.anchors, self.min_score),
            NMS_IOU,
        );
        let s = INPUT as f32;
        let to_img = |x: f32, y: f32| lb.to_image(x * s, y * s);
        Ok(raw
            .into_iter()
            .map(|r| {
                let b = r.bbox();
                let (x0, y0) = to_img(b.x0, b.y0);
                let (x1, y1) = to_img(b.x1, b.y1);
                let mut kp = [(0f32, 0f32); NUM_KEYPOINTS];
                for (k, p) in kp.iter_mut().enumerate() {
                    *p = to_img(r.coords[4 + 2 * k], r.coords[5 + 2 * k]);
                }
                Palm {
                    bbox: BBox::new(x0, y0, x1, y1),
                    keypoints: kp,
                    score: r.score,
                }
            })
            .collect())
    }
}

/// The palm model's raw outputs for `img` (for parity checks against the TFLite reference).
pub fn raw_outputs(det: &PalmDetector, input_192: &RgbImage) -> Result<(Vec<f32>, Vec<f32>)> {
    ensure!(
        input_192.width() == INPUT && input_192.height() == INPUT,
        "needs a 192×192 image"
    );
    let input = imgops::nhwc(input_192, |v| v as f32 / 255.0);
    let outs = runtime::run(&det.plan, vec![input])?;
    let b = runtime::floats(outs.first().context("no boxes")?)?.to_vec();
    let s = runtime::floats(outs.get(1).context("no scores")?)?.to_vec();
    Ok((b, s))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn anchors_match_mediapipe_layout() {
        let a = anchors();
        assert_eq!(a.len(), NUM_ANCHORS);
        // first layer: 24×24, 2 per cell
        assert_eq!(
            a[0],
            Anchor {
                x: 0.5 / 24.0,
                y: 0.5 / 24.0
            }
        );
        assert_eq!(a[1], a[0]);
        assert_eq!(a[2].x, 1.5 / 24.0);
        // second group: 12×12 with 6 per cell starts at 1152
        assert_eq!(
            a[1152],
            Anchor {
                x: 0.5 / 12.0,
                y: 0.5 / 12.0
            }
        );
        assert_eq!(a[1157], a[1152]);
        assert_eq!(a[1158].x, 1.5 / 12.0);
        assert_eq!(
            a[2015],
            Anchor {
                x: 11.5 / 12.0,
                y: 11.5 / 12.0
            }
        );
    }

    #[test]
    fn decode_applies_anchor_offsets() {
        let anchors = [Anchor { x: 0.5, y: 0.25 }];
        let mut boxes = [0f32; 18];
        boxes[0] = 19.2; // +0.1
        boxes[2] = 96.0; // w 0.5
        boxes[3] = 48.0; // h 0.25
        boxes[4] = -19.2;
        let d = decode(&boxes, &[0.0], &anchors, 0.4);
        assert_eq!(d.len(), 1);
        let c = d[0].coords;
        assert!((c[0] - 0.6).abs() < 1e-6 && (c[1] - 0.25).abs() < 1e-6);
        assert!((c[2] - 0.5).abs() < 1e-6 && (c[3] - 0.25).abs() < 1e-6);
        assert!((c[4] - 0.4).abs() < 1e-6);
        assert!((d[0].score - 0.5).abs() < 1e-6);
        assert!(decode(&boxes, &[-1.0], &anchors, 0.5).is_empty());
    }

    #[test]
    fn weighted_nms_averages_clusters() {
        let mk = |cx: f32, score: f32| {
            let mut coords = [0f32; 18];
            coords[0] = cx;
            coords[1] = 0.5;
            coords[2] = 0.2;
            coords[3] = 0.2;
            Raw { coords, score }
        };
        let out = weighted_nms(vec![mk(0.50, 0.9), mk(0.52, 0.3), mk(0.9, 0.8)], 0.3);
        assert_eq!(out.len(), 2);
        assert!((out[0].score - 0.9).abs() < 1e-6);
        let want = (0.50 * 0.9 + 0.52 * 0.3) / 1.2;
        assert!((out[0].coords[0] - want).abs() < 1e-6);
        assert!((out[1].coords[0] - 0.9).abs() < 1e-6);
    }

    #[test]
    fn hand_roi_rotates_towards_the_fingers() {
        // Upright hand: wrist below the middle MCP → no rotation, ROI shifted up by half a palm.
        let mut kp = [(0f32, 0f32); NUM_KEYPOINTS];
        kp[0] = (100.0, 120.0);
        kp[2] = (100.0, 80.0);
        let p = Palm {
            bbox: BBox::new(80.0, 80.0, 120.0, 120.0),
            keypoints: kp,
            score: 1.0,
        };
        let r = p.hand_roi();
        assert!(r.rotation.abs() < 1e-6);
        assert!(
            (r.cx - 100.0).abs() < 1e-4 && (r.cy - 80.0).abs() < 1e-4,
            "{r:?}"
        );
        assert!((r.size - 104.0).abs() < 1e-4);
        // Fingers pointing right (+x): rotation +90°, shift goes to +x.
        kp[2] = (140.0, 120.0);
        let p = Palm { keypoints: kp, ..p };
        let r = p.hand_roi();
        assert!(
            (r.rotation - std::f32::consts::FRAC_PI_2).abs() < 1e-6,
            "{r:?}"
        );
        assert!(
            (r.cx - 120.0).abs() < 1e-4 && (r.cy - 100.0).abs() < 1e-4,
            "{r:?}"
        );
        // The crop's "up" (v = 0) lies towards the fingers.
        let (x, _) = r.to_image(0.5, 0.0);
        assert!(x > r.cx);
    }
}
