//! The frozen backbone seen through a small trait, and its EfficientNet-Lite0 implementation
//! (an adapter over the crate's single loader, [`crate::models::Backbone`]).
//!
//! The detector only needs "image in, c3/c4 (and optionally c5) maps out"; keeping that behind
//! [`FeatureExtractor`] lets tests and benchmarks of the trainable head use a cheap deterministic
//! extractor when the model file is absent.

use std::path::{Path, PathBuf};

use anyhow::{Result, ensure};
use image::RgbImage;
use serde::{Deserialize, Serialize};

use crate::models::{self, ModelId};

/// Input sides are padded to multiples of this (the c5 stride) so c3/c4/c5 nest exactly 2:1.
pub const STRIDE: usize = models::backbone::STRIDE;

/// Which backbone produced a set of features; recorded in the model and checked on load.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct BackboneInfo {
    pub name: String,
    /// SHA-256 of the weights file (the ONNX), so a model is never run on other features.
    pub sha256: String,
    pub c3_channels: usize,
    pub c4_channels: usize,
    pub c5_channels: usize,
}

/// A CHW feature map of one image (the layout the ONNX backbone emits).
#[derive(Clone, Debug, PartialEq)]
pub struct FeatureMap {
    pub channels: usize,
    pub height: usize,
    pub width: usize,
    pub data: Vec<f32>,
}

impl FeatureMap {
    pub fn new(channels: usize, height: usize, width: usize, data: Vec<f32>) -> Result<Self> {
        ensure!(
            data.len() == channels * height * width,
            "feature map data has {} values, expected {channels}×{height}×{width}",
            data.len()
        );
        Ok(Self {
            channels,
            height,
            width,
            data,
        })
    }

    fn from_models(m: models::backbone::FeatureMap) -> Result<Self> {
        Self::new(m.channels, m.height, m.width, m.data)
    }
}

/// c3 (stride 8), c4 (stride 16) and, when asked for, c5 (stride 32) of one image, computed on
/// the image padded right/bottom to `padded_size` (width, height).
#[derive(Clone, Debug)]
pub struct FeatureMaps {
    pub c3: FeatureMap,
    pub c4: FeatureMap,
    pub c5: Option<FeatureMap>,
    pub image_size: (u32, u32),
    pub padded_size: (u32, u32),
}

impl FeatureMaps {
    /// Checks that the maps nest as strides 8/16/32 of the padded size.
    pub fn validate(&self, info: &BackboneInfo) -> Result<()> {
        let (pw, ph) = (self.padded_size.0 as usize, self.padded_size.1 as usize);
        let mut levels = vec![
            ("c3", &self.c3, 8, info.c3_channels),
            ("c4", &self.c4, 16, info.c4_channels),
        ];
        if let Some(c5) = &self.c5 {
            levels.push(("c5", c5, 32, info.c5_channels));
        }
        for (name, m, stride, ch) in levels {
            ensure!(
                m.height * stride == ph && m.width * stride == pw && m.channels == ch,
                "backbone {}: {name} is {}×{}×{}, expected {ch}×{}×{} for a {pw}×{ph} input",
                info.name,
                m.channels,
                m.height,
                m.width,
                ph / stride,
                pw / stride
            );
        }
        Ok(())
    }
}

/// A frozen image → multi-scale feature function.
pub trait FeatureExtractor: Send + Sync {
    fn info(&self) -> &BackboneInfo;
    /// c3 and c4, plus c5 when `with_c5` (heads that do not read c5 skip its cost).
    fn extract(&self, img: &RgbImage, with_c5: bool) -> Result<FeatureMaps>;
}

/// Padded input size for an image: each side rounded up to a multiple of [`STRIDE`].
pub fn padded_size(w: u32, h: u32) -> (u32, u32) {
    let s = STRIDE as u32;
    (w.div_ceil(s) * s, h.div_ceil(s) * s)
}

/// EfficientNet-Lite0 through [`models::Backbone`]: c3/c4 natively, c5 by tract.
pub struct EffNetBackbone {
    inner: models::Backbone,
    info: BackboneInfo,
}

impl EffNetBackbone {
    /// Load the ONNX at `path`; its SHA-256 identifies the backbone in trained models.
    pub fn from_file(path: &Path) -> Result<Self> {
        ensure!(
            path.is_file(),
            "backbone {} not found (run `showtell models fetch`, or pass --backbone <onnx>)",
            path.display()
        );
        let sha256 = crate::util::sha256_file(path)?;
        Ok(Self {
            inner: models::Backbone::from_file(path)?,
            info: BackboneInfo {
                name: "efficientnet_lite0".into(),
                sha256,
                c3_channels: 40,
                c4_channels: 112,
                c5_channels: 1280,
            },
        })
    }

    /// `explicit`, else the crate's model cache ([`models::ensure`], which fetches and
    /// converts the model on a fresh machine).
    pub fn locate(explicit: Option<&Path>) -> Result<PathBuf> {
        match explicit {
            Some(p) => Ok(p.to_path_buf()),
            None => models::ensure(&[ModelId::EfficientNetLite0])?.onnx(ModelId::EfficientNetLite0),
        }
    }

    /// [`Self::locate`] then [`Self::from_file`].
    pub fn load(explicit: Option<&Path>) -> Result<Self> {
        Self::from_file(&Self::locate(explicit)?)
    }

    /// Use `n` threads for tract's matrix products (process-wide setting). The native c3/c4
    /// path the default head runs on uses rayon's pool instead.
    pub fn set_threads(n: usize) {
        models::runtime::set_threads(n);
    }

    /// The model runner underneath (for benchmarks that time tract against the native path).
    pub fn runner(&self) -> &models::Backbone {
        &self.inner
    }
}

impl FeatureExtractor for EffNetBackbone {
    fn info(&self) -> &BackboneInfo {
        &self.info
    }

    fn extract(&self, img: &RgbImage, with_c5: bool) -> Result<FeatureMaps> {
        let f = if with_c5 {
            let f = self.inner.features(img)?;
            FeatureMaps {
                c3: FeatureMap::from_models(f.c3)?,
                c4: FeatureMap::from_models(f.c4)?,
                c5: Some(FeatureMap::from_models(f.c5)?),
                image_size: f.image_size,
                padded_size: f.padded_size,
            }
        } else {
            let f = self.inner.features_c4(img)?;
            FeatureMaps {
                c3: FeatureMap::from_models(f.c3)?,
                c4: FeatureMap::from_models(f.c4)?,
                c5: None,
                image_size: f.image_size,
                padded_size: f.padded_size,
            }
        };
        f.validate(&self.info)?;
        Ok(f)
    }
}

/// A cheap, deterministic, non-learned extractor (average colour and colour gradients pooled at
/// strides 8/16/32), for tests and benchmarks of the trainable head where the real backbone file
/// is absent. Its features carry enough colour/position signal to learn coloured objects.
pub struct PooledColorFeatures {
    info: BackboneInfo,
}

impl PooledColorFeatures {
    pub const C3: usize = 12;
    pub const C4: usize = 16;
    pub const C5: usize = 24;

    pub fn new() -> Self {
        Self {
            info: BackboneInfo {
                name: "pooled_color".into(),
                sha256: "none".into(),
                c3_channels: Self::C3,
                c4_channels: Self::C4,
                c5_channels: Self::C5,
            },
        }
    }
}

impl Default for PooledColorFeatures {
    fn default() -> Self {
        Self::new()
    }
}

impl FeatureExtractor for PooledColorFeatures {
    fn info(&self) -> &BackboneInfo {
        &self.info
    }

    fn extract(&self, img: &RgbImage, with_c5: bool) -> Result<FeatureMaps> {
        let (w, h) = (img.width(), img.height());
        ensure!(w > 0 && h > 0, "empty image");
        let (pw, ph) = padded_size(w, h);
        let pool = |stride: usize, channels: usize| -> Result<FeatureMap> {
            let (fw, fh) = (pw as usize / stride, ph as usize / stride);
            let mut data = vec![0f32; channels * fh * fw];
            for fy in 0..fh {
                for fx in 0..fw {
                    let mut s = [0f32; 9];
                    let mut n = 0f32;
                    for y in fy * stride..((fy + 1) * stride).min(h as usize) {
                        for x in fx * stride..((fx + 1) * stride).min(w as usize) {
                            let p = img.get_pixel(x as u32, y as u32).0;
                            let q = img.get_pixel((x as u32 + 1).min(w - 1), y as u32).0;
                            let r = img.get_pixel(x as u32, (y as u32 + 1).min(h - 1)).0;
                            for c in 0..3 {
                                let v = p[c] as f32 / 255.0;
                                s[c] += v;
                                s[3 + c] += (q[c] as f32 / 255.0 - v).abs();
                                s[6 + c] += (r[c] as f32 / 255.0 - v).abs();
                            }
                            n += 1.0;
                        }
                    }
                    let i = fy * fw + fx;
                    for c in 0..channels {
                        let base = if n > 0.0 { s[c % 9] / n } else { 0.0 };
                        // Extra channels: squares and products give the head non-linear colour
                        // cues (e.g. "red and not bright") without a learned backbone.
                        let v = match c / 9 {
                            0 => base,
                            1 => base * base,
                            _ => base * if n > 0.0 { s[(c + 1) % 3] / n } else { 0.0 },
                        };
                        data[c * fh * fw + i] = v;
                    }
                }
            }
            FeatureMap::new(channels, fh, fw, data)
        };
        Ok(FeatureMaps {
            c3: pool(8, Self::C3)?,
            c4: pool(16, Self::C4)?,
            c5: if with_c5 {
                Some(pool(32, Self::C5)?)
            } else {
                None
            },
            image_size: (w, h),
            padded_size: (pw, ph),
        })
    }
}
