//! SSD-MobileNetV2 trained on Open Images v4 (24 classes), from MediaPipe's Objectron assets.
//!
//! Anchors and box decoding follow MediaPipe's `object_detection_oid_v4` graph
//! (`SsdAnchorsCalculator`: 6 layers, strides 16…512, scales 0.2–0.95, aspect ratios 1, 2, ½, 3,
//! ⅓ with an interpolated-scale anchor, 3 anchors in the lowest layer; `TensorsToDetections`:
//! (ty, tx, th, tw) with scales 10, 10, 5, 5, exponential sizes, sigmoid scores, class 0 =
//! background ignored), followed by per-class NMS.

use std::path::Path;

use anyhow::{Context, Result, ensure};
use image::RgbImage;
use serde::{Deserialize, Serialize};

use super::imgops;
use super::runtime::{self, Plan};
use super::{ModelId, ModelPaths};
use crate::primitives::BBox;

pub const INPUT: u32 = 300;
pub const NUM_ANCHORS: usize = 1917;
pub const NUM_CLASSES: usize = 24;
const LABELS_FILE: &str = "labels.txt";

/// An SSD anchor in normalised coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Anchor {
    pub cx: f32,
    pub cy: f32,
    pub w: f32,
    pub h: f32,
}

fn layer_scale(min: f32, max: f32, i: usize, n: usize) -> f32 {
    if n == 1 {
        (min + max) / 2.0
    } else {
        min + (max - min) * i as f32 / (n - 1) as f32
    }
}

/// MediaPipe `SsdAnchorsCalculator` with the OIDv4 SSD options.
pub fn anchors() -> Vec<Anchor> {
    let strides = [16usize, 32, 64, 128, 256, 512];
    let ratios = [1.0f32, 2.0, 0.5, 3.0, 0.3333];
    let (min_s, max_s) = (0.2f32, 0.95f32);
    let n = strides.len();
    let mut out = Vec::with_capacity(NUM_ANCHORS);
    for (layer, &stride) in strides.iter().enumerate() {
        let scale = layer_scale(min_s, max_s, layer, n);
        let mut shapes: Vec<(f32, f32)> = Vec::new(); // (scale, aspect)
        if layer == 0 {
            shapes.extend([(0.1, 1.0), (scale, 2.0), (scale, 0.5)]);
        } else {
            shapes.extend(ratios.iter().map(|&r| (scale, r)));
            let next = if layer == n - 1 {
                1.0
            } else {
                layer_scale(min_s, max_s, layer + 1, n)
            };
            shapes.push(((scale * next).sqrt(), 1.0));
        }
        let fm = (INPUT as usize).div_ceil(stride);
        for y in 0..fm {
            for x in 0..fm {
                for &(s, r) in &shapes {
                    let rs = r.sqrt();
                    out.push(Anchor {
                        cx: (x as f32 + 0.5) / fm as f32,
                        cy: (y as f32 + 0.5) / fm as f32,
                        w: s * rs,
                        h: s / rs,
                    });
                }
            }
        }
    }
    out
}

/// A detection in image pixels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Detection {
    pub bbox: BBox,
    pub class: usize,
    pub label: String,
    pub score: f32,
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// Decode one anchor's (ty, tx, th, tw) into a normalised (x0, y0, x1, y1) box.
pub fn decode_box(raw: &[f32], a: &Anchor) -> BBox {
    let cy = raw[0] / 10.0 * a.h + a.cy;
    let cx = raw[1] / 10.0 * a.w + a.cx;
    let h = (raw[2] / 5.0).exp() * a.h;
    let w = (raw[3] / 5.0).exp() * a.w;
    BBox::new(cx - w / 2.0, cy - h / 2.0, cx + w / 2.0, cy + h / 2.0)
}

/// Greedy per-class NMS, best first.
pub fn nms_per_class(mut dets: Vec<Detection>, iou: f32, max: usize) -> Vec<Detection> {
    dets.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut keep: Vec<Detection> = Vec::new();
    for d in dets {
        if keep.len() >= max {
            break;
        }
        if keep
            .iter()
            .all(|k| k.class != d.class || k.bbox.iou(&d.bbox) <= iou)
        {
            keep.push(d);
        }
    }
    keep
}

pub struct Ssd {
    plan: Plan,
    anchors: Vec<Anchor>,
    pub labels: Vec<String>,
    pub min_score: f32,
    pub nms_iou: f32,
    pub max_detections: usize,
}

impl Ssd {
    pub fn load(paths: &ModelPaths) -> Result<Self> {
        let dir = paths.dir(ModelId::SsdOidv4)?;
        Self::from_files(&paths.onnx(ModelId::SsdOidv4)?, &dir.join(LABELS_FILE))
    }

    pub fn from_files(model: &Path, label_file: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(label_file)
            .with_context(|| format!("reading the label map {}", label_file.display()))?;
        let labels: Vec<String> = text.lines().map(|l| l.trim().to_string()).collect();
        ensure!(
            labels.len() == NUM_CLASSES,
            "{}: {} labels, expected {NUM_CLASSES}",
            label_file.display(),
            labels.len()
        );
        let plan = runtime::load_onnx(model, &[&[1, INPUT as usize, INPUT as usize, 3]], None)?;
        Ok(Self {
            plan,
            anchors: anchors(),
            labels,
            min_score: 0.3,
            nms_iou: 0.5,
            max_detections: 100,
        })
    }

    /// Raw (box encodings, class logits) for an image already 300×300.
    pub fn raw(&self, img300: &RgbImage) -> Result<(Vec<f32>, Vec<f32>)> {
        ensure!(
            img300.width() == INPUT && img300.height() == INPUT,
            "SSD input must be 300×300"
        );
        let input = imgops::nhwc(img300, |v| v as f32 / 127.5 - 1.0);
        let outs = runtime::run(&self.plan, vec![input])?;
        ensure!(outs.len() == 2, "SSD returned {} outputs", outs.len());
        let b = runtime::floats(&outs[0])?.to_vec();
        let c = runtime::floats(&outs[1])?.to_vec();
        ensure!(
            b.len() == NUM_ANCHORS * 4 && c.len() == NUM_ANCHORS * NUM_CLASSES,
            "SSD outputs of {} and {} values",
            b.len(),
            c.len()
        );
        Ok((b, c))
    }

    /// Detections in `img` (resized to 300×300, no letterbox, as MediaPipe feeds it).
    pub fn detect(&self, img: &RgbImage) -> Result<Vec<Detection>> {
        ensure!(img.width() > 0 && img.height() > 0, "empty image");
        let (b, c) = self.raw(&imgops::resize_rgb(img, INPUT, INPUT))?;
        let (w, h) = (img.width() as f32, img.height() as f32);
        let mut dets = Vec::new();
        for (i, a) in self.anchors.iter().enumerate() {
            let logits = &c[i * NUM_CLASSES..(i + 1) * NUM_CLASSES];
            for (class, &l) in logits.iter().enumerate().skip(1) {
                let score = sigmoid(l);
                if score < self.min_score {
                    continue;
                }
                let bb = decode_box(&b[i * 4..i * 4 + 4], a);
                dets.push(Detection {
                    bbox: bb.scale(w, h).clamp(w, h),
                    class,
                    label: self.labels[class].clone(),
                    score,
                });
            }
        }
        Ok(nms_per_class(dets, self.nms_iou, self.max_detections))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn anchor_count_and_shapes() {
        let a = anchors();
        assert_eq!(a.len(), NUM_ANCHORS);
        // lowest layer: 19×19 × 3, first anchor the small square of scale 0.1
        assert!((a[0].w - 0.1).abs() < 1e-6 && (a[0].h - 0.1).abs() < 1e-6);
        assert!((a[1].w / a[1].h - 2.0).abs() < 1e-5);
        assert!((a[0].cx - 0.5 / 19.0).abs() < 1e-6);
        // second layer starts at 19·19·3 = 1083 with 6 anchors per cell on a 10×10 map
        let l1 = a[1083];
        let s1 = 0.2 + 0.75 / 5.0;
        assert!((l1.w - s1).abs() < 1e-6 && (l1.cx - 0.05).abs() < 1e-6);
        let interp = a[1083 + 5];
        let s2: f32 = 0.2 + 0.75 * 2.0 / 5.0;
        assert!((interp.w - (s1 * s2).sqrt()).abs() < 1e-6);
        // last layer: 1×1 cell, interpolated scale uses 1.0
        let last = a[NUM_ANCHORS - 1];
        assert!((last.w - 0.95f32.sqrt()).abs() < 1e-6 && last.cx == 0.5);
    }

    #[test]
    fn decode_zero_is_the_anchor() {
        let a = Anchor {
            cx: 0.5,
            cy: 0.4,
            w: 0.2,
            h: 0.1,
        };
        let b = decode_box(&[0.0; 4], &a);
        assert!((b.x0 - 0.4).abs() < 1e-6 && (b.y1 - 0.45).abs() < 1e-6);
        let b = decode_box(&[10.0, 0.0, 5.0 * 2f32.ln(), 0.0], &a);
        assert!((b.center().1 - 0.5).abs() < 1e-6 && (b.height() - 0.2).abs() < 1e-6);
    }

    #[test]
    fn nms_is_per_class() {
        let d = |class, score, x0: f32| Detection {
            bbox: BBox::new(x0, 0.0, x0 + 10.0, 10.0),
            class,
            label: String::new(),
            score,
        };
        let out = nms_per_class(
            vec![
                d(1, 0.9, 0.0),
                d(1, 0.8, 1.0),
                d(2, 0.7, 1.0),
                d(1, 0.6, 50.0),
            ],
            0.5,
            10,
        );
        let got: Vec<(usize, f32)> = out.iter().map(|d| (d.class, d.score)).collect();
        assert_eq!(got, vec![(1, 0.9), (2, 0.7), (1, 0.6)]);
    }
}
