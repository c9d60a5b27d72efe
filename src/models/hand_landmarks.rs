//! MediaPipe hand landmarks (full) on the rotated palm crop, and [`HandDetector`], which chains
//! palm detection → hand region → landmarks per frame (no tracking between frames: the SODC
//! step treats frames independently).

use std::path::Path;

use anyhow::{Result, ensure};
use image::RgbImage;
use serde::{Deserialize, Serialize};

use super::imgops::{self, RotatedRect};
use super::palm::{Palm, PalmDetector};
use super::runtime::{self, Plan};
use super::{ModelId, ModelPaths};
use crate::primitives::BBox;

pub const INPUT: u32 = 224;
pub const NUM_LANDMARKS: usize = 21;
/// MediaPipe's hand presence threshold.
pub const MIN_PRESENCE: f32 = 0.5;

/// One hand in image pixels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Hand {
    /// 21 × (x, y, z): x, y in image pixels; z relative depth (wrist ≈ 0, smaller = nearer), in
    /// the same pixel scale.
    pub landmarks: Vec<[f32; 3]>,
    /// Probability that the crop holds a hand.
    pub presence: f32,
    /// The model's handedness output: MediaPipe's "Left" score, which assumes a mirrored
    /// (selfie) image, so for an unmirrored camera image > 0.5 means the person's RIGHT hand
    /// (checked on 04_coffee: the kettle hand scores ~0.97, the watch-wearing mug hand ~0.01).
    pub handedness: f32,
    pub palm_score: f32,
    /// The crop the landmarks came from.
    pub roi: RotatedRect,
}

impl Hand {
    /// Tight box around the 21 landmarks.
    pub fn bbox(&self) -> BBox {
        let mut b = BBox::new(f32::MAX, f32::MAX, f32::MIN, f32::MIN);
        for p in &self.landmarks {
            b.x0 = b.x0.min(p[0]);
            b.y0 = b.y0.min(p[1]);
            b.x1 = b.x1.max(p[0]);
            b.y1 = b.y1.max(p[1]);
        }
        b
    }

    /// Is it the person's right hand, for an unmirrored camera image?
    pub fn is_right_hand(&self) -> bool {
        self.handedness > 0.5
    }
}

/// Raw model outputs for one crop.
#[derive(Debug, Clone, PartialEq)]
pub struct LandmarkOutput {
    /// 21 × (x, y, z) in crop pixels (0..224).
    pub landmarks: Vec<[f32; 3]>,
    pub presence: f32,
    pub handedness: f32,
}

pub struct HandLandmarker {
    plan: Plan,
}

impl HandLandmarker {
    pub fn load(paths: &ModelPaths) -> Result<Self> {
        Self::from_file(&paths.onnx(ModelId::HandLandmarks)?)
    }

    pub fn from_file(path: &Path) -> Result<Self> {
        let plan = runtime::load_onnx(path, &[&[1, INPUT as usize, INPUT as usize, 3]], None)?;
        Ok(Self { plan })
    }

    /// Run on a 224×224 crop.
    pub fn run_crop(&self, crop: &RgbImage) -> Result<LandmarkOutput> {
        ensure!(
            crop.width() == INPUT && crop.height() == INPUT,
            "landmark crop is {}×{}, expected {INPUT}×{INPUT}",
            crop.width(),
            crop.height()
        );
        let input = imgops::nhwc(crop, |v| v as f32 / 255.0);
        let outs = runtime::run(&self.plan, vec![input])?;
        ensure!(
            outs.len() == 4,
            "landmark model returned {} outputs",
            outs.len()
        );
        let lm = runtime::floats(&outs[0])?;
        ensure!(
            lm.len() == 3 * NUM_LANDMARKS,
            "{} landmark values",
            lm.len()
        );
        let presence = *runtime::floats(&outs[1])?.first().unwrap_or(&0.0);
        let handedness = *runtime::floats(&outs[2])?.first().unwrap_or(&0.0);
        Ok(LandmarkOutput {
            landmarks: lm.chunks(3).map(|c| [c[0], c[1], c[2]]).collect(),
            presence,
            handedness,
        })
    }

    /// Landmarks of the hand in `roi` of `img`, in image pixels.
    pub fn run(
        &self,
        img: &RgbImage,
        roi: &RotatedRect,
    ) -> Result<(LandmarkOutput, Vec<[f32; 3]>)> {
        let crop = roi.crop(img, INPUT);
        let out = self.run_crop(&crop)?;
        let projected = project(&out.landmarks, roi);
        Ok((out, projected))
    }
}

/// Crop pixels → image pixels (MediaPipe's `LandmarkProjectionCalculator`); z is scaled like x.
pub fn project(landmarks: &[[f32; 3]], roi: &RotatedRect) -> Vec<[f32; 3]> {
    let s = INPUT as f32;
    landmarks
        .iter()
        .map(|p| {
            let (x, y) = roi.to_image(p[0] / s, p[1] / s);
            [x, y, p[2] / s * roi.size]
        })
        .collect()
}

/// Palm detection + landmarks: all hands of a frame.
pub struct HandDetector {
    pub palms: PalmDetector,
    pub landmarks: HandLandmarker,
    /// At most this many hands (the palms with the best scores are tried first).
    pub max_hands: usize,
    pub min_presence: f32,
}

impl HandDetector {
    pub fn load(paths: &ModelPaths) -> Result<Self> {
        Ok(Self {
            palms: PalmDetector::load(paths)?,
            landmarks: HandLandmarker::load(paths)?,
            max_hands: 2,
            min_presence: MIN_PRESENCE,
        })
    }

    /// Hands in `img`, in palm-score order. Two palms that end on the same hand (landmark boxes
    /// overlapping by IoU > 0.5) count once.
    pub fn detect(&self, img: &RgbImage) -> Result<Vec<Hand>> {
        let palms = self.palms.detect(img)?;
        let mut hands: Vec<Hand> = Vec::new();
        for palm in palms {
            if hands.len() >= self.max_hands {
                break;
            }
            if let Some(h) = self.hand_from_palm(img, &palm)? {
                let b = h.bbox();
                if hands.iter().all(|k| k.bbox().iou(&b) <= 0.5) {
                    hands.push(h);
                }
            }
        }
        Ok(hands)
    }

    fn hand_from_palm(&self, img: &RgbImage, palm: &Palm) -> Result<Option<Hand>> {
        let roi = palm.hand_roi();
        let (out, landmarks) = self.landmarks.run(img, &roi)?;
        if out.presence < self.min_presence {
            return Ok(None);
        }
        Ok(Some(Hand {
            landmarks,
            presence: out.presence,
            handedness: out.handedness,
            palm_score: palm.score,
            roi,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn projection_inverts_the_crop() {
        let roi = RotatedRect {
            cx: 300.0,
            cy: 200.0,
            size: 112.0,
            rotation: 0.7,
        };
        // A crop-pixel point maps to where the crop sampled it.
        let p = project(&[[56.0, 168.0, 22.4]], &roi)[0];
        let (x, y) = roi.to_image(0.25, 0.75);
        assert!((p[0] - x).abs() < 1e-4 && (p[1] - y).abs() < 1e-4);
        assert!((p[2] - 11.2).abs() < 1e-4);
        // the centre stays the centre
        let c = project(&[[112.0, 112.0, 0.0]], &roi)[0];
        assert!((c[0] - 300.0).abs() < 1e-4 && (c[1] - 200.0).abs() < 1e-4);
    }

    #[test]
    fn hand_bbox_spans_landmarks() {
        let h = Hand {
            landmarks: vec![[1.0, 5.0, 0.0], [4.0, 2.0, 0.0], [3.0, 9.0, 0.0]],
            presence: 1.0,
            handedness: 0.2,
            palm_score: 0.9,
            roi: RotatedRect {
                cx: 0.0,
                cy: 0.0,
                size: 1.0,
                rotation: 0.0,
            },
        };
        assert_eq!(h.bbox(), BBox::new(1.0, 2.0, 4.0, 9.0));
        assert!(!h.is_right_hand());
    }
}
