//! The frozen backbone seen through a small trait, and an EfficientNet-Lite0 implementation run by
//! tract.
//!
//! The detector only needs "image in, c3/c4/c5 maps out"; keeping that behind
//! [`FeatureExtractor`] lets the crate's shared model loader (`src/models`) plug in without the
//! detector knowing how models are fetched, and lets tests use a cheap deterministic extractor.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use anyhow::{Context, Result, anyhow, bail, ensure};
use image::RgbImage;
use serde::{Deserialize, Serialize};
use tract_onnx::prelude::*;

/// Input sides are padded to multiples of this (the c5 stride) so c3/c4/c5 nest exactly 2:1.
pub const STRIDE: usize = 32;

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
}

/// c3 (stride 8), c4 (stride 16) and c5 (stride 32) of one image, computed on the image padded
/// right/bottom to `padded_size` (width, height).
#[derive(Clone, Debug)]
pub struct FeatureMaps {
    pub c3: FeatureMap,
    pub c4: FeatureMap,
    pub c5: FeatureMap,
    pub image_size: (u32, u32),
    pub padded_size: (u32, u32),
}

impl FeatureMaps {
    /// Checks that the maps nest as strides 8/16/32 of the padded size.
    pub fn validate(&self, info: &BackboneInfo) -> Result<()> {
        let (pw, ph) = (self.padded_size.0 as usize, self.padded_size.1 as usize);
        for (name, m, stride, ch) in [
            ("c3", &self.c3, 8, info.c3_channels),
            ("c4", &self.c4, 16, info.c4_channels),
            ("c5", &self.c5, 32, info.c5_channels),
        ] {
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
    fn extract(&self, img: &RgbImage) -> Result<FeatureMaps>;
}

/// Padded input size for an image: each side rounded up to a multiple of [`STRIDE`].
pub fn padded_size(w: u32, h: u32) -> (u32, u32) {
    let s = STRIDE as u32;
    (w.div_ceil(s) * s, h.div_ceil(s) * s)
}

type Plan = Arc<TypedRunnableModel>;

/// EfficientNet-Lite0 (ONNX with outputs `c3`, `c4`, `c5`; input `(x − 127) / 128` RGB NCHW),
/// one optimised tract plan per input size.
pub struct TractBackbone {
    path: PathBuf,
    info: BackboneInfo,
    plans: Mutex<HashMap<(usize, usize), Plan>>,
}

/// File name of the EfficientNet-Lite0 ONNX inside the model cache.
pub const EFFNET_CACHE_PATH: &str = "efficientnet_lite0/efficientnet_lite0.onnx";

impl TractBackbone {
    /// Load the ONNX at `path`; its SHA-256 identifies the backbone in trained models.
    pub fn from_file(path: &Path) -> Result<Self> {
        ensure!(
            path.is_file(),
            "backbone {} not found (run `showtell models fetch`, or pass --backbone <onnx>)",
            path.display()
        );
        let sha256 = crate::util::sha256_file(path)?;
        Ok(Self {
            path: path.to_path_buf(),
            info: BackboneInfo {
                name: "efficientnet_lite0".into(),
                sha256,
                c3_channels: 40,
                c4_channels: 112,
                c5_channels: 1280,
            },
            plans: Mutex::new(HashMap::new()),
        })
    }

    /// `explicit`, else `$SHOWTELL_BACKBONE`, else the model cache (`$SHOWTELL_MODELS`, default
    /// `~/.cache/showtell/models`).
    pub fn locate(explicit: Option<&Path>) -> Result<PathBuf> {
        if let Some(p) = explicit {
            return Ok(p.to_path_buf());
        }
        if let Some(p) = std::env::var_os("SHOWTELL_BACKBONE") {
            return Ok(PathBuf::from(p));
        }
        let cache = match std::env::var_os("SHOWTELL_MODELS") {
            Some(p) => PathBuf::from(p),
            None => {
                let home = std::env::var_os("HOME")
                    .context("neither SHOWTELL_MODELS nor HOME is set: cannot find the backbone")?;
                PathBuf::from(home).join(".cache/showtell/models")
            }
        };
        Ok(cache.join(EFFNET_CACHE_PATH))
    }

    /// Use `n` threads for tract's matrix products (process-wide setting).
    pub fn set_threads(n: usize) {
        use tract_linalg::multithread::{Executor, set_default_executor};
        if n <= 1 {
            set_default_executor(Executor::SingleThread);
        } else {
            set_default_executor(Executor::multithread(n));
        }
    }

    fn plan(&self, h: usize, w: usize) -> Result<Plan> {
        let mut plans = self
            .plans
            .lock()
            .map_err(|_| anyhow!("backbone plan cache poisoned"))?;
        if let Some(p) = plans.get(&(h, w)) {
            return Ok(p.clone());
        }
        let err = |e: TractError| anyhow!("{e:?}");
        let plan = tract_onnx::onnx()
            .model_for_path(&self.path)
            .map_err(err)
            .and_then(|m| {
                m.with_input_fact(0, f32::fact([1, 3, h, w]).into())
                    .map_err(err)
            })
            .and_then(|m| m.with_outputs_by_name(["c3", "c4", "c5"]).map_err(err))
            .and_then(|m| m.into_optimized().map_err(err))
            .and_then(|m| m.into_runnable().map_err(err))
            .with_context(|| format!("preparing backbone {} for {w}×{h}", self.path.display()))?;
        if plans.len() >= 4 {
            plans.clear();
        }
        plans.insert((h, w), plan.clone());
        Ok(plan)
    }
}

impl FeatureExtractor for TractBackbone {
    fn info(&self) -> &BackboneInfo {
        &self.info
    }

    fn extract(&self, img: &RgbImage) -> Result<FeatureMaps> {
        let (w, h) = (img.width(), img.height());
        ensure!(w > 0 && h > 0, "empty image");
        let (pw, ph) = padded_size(w, h);
        let (pwu, phu) = (pw as usize, ph as usize);
        let plane = pwu * phu;
        let mut data = vec![0f32; 3 * plane];
        for (x, y, p) in img.enumerate_pixels() {
            let i = y as usize * pwu + x as usize;
            for c in 0..3 {
                data[c * plane + i] = (p.0[c] as f32 - 127.0) / 128.0;
            }
        }
        let input = Tensor::from_shape(&[1, 3, phu, pwu], &data).map_err(|e| anyhow!("{e:?}"))?;
        let plan = self.plan(phu, pwu)?;
        let outs = plan
            .run(tvec![input.into_tvalue()])
            .map_err(|e| anyhow!("{e:?}"))
            .context("running the backbone")?;
        let mut maps = Vec::with_capacity(3);
        for (name, t) in ["c3", "c4", "c5"].iter().zip(outs.iter()) {
            let s = t.shape();
            if s.len() != 4 || s[0] != 1 {
                bail!("backbone output {name} has shape {s:?}, expected [1, C, H, W]");
            }
            let plain = t
                .try_as_plain_ram()
                .map_err(|e| anyhow!("backbone output {name} is not in memory: {e:?}"))?;
            let v = plain
                .as_slice::<f32>()
                .map_err(|e| anyhow!("backbone output {name} is not f32: {e:?}"))?;
            maps.push(FeatureMap::new(s[1], s[2], s[3], v.to_vec())?);
        }
        let [c3, c4, c5]: [FeatureMap; 3] = maps
            .try_into()
            .map_err(|_| anyhow!("backbone returned fewer than 3 outputs"))?;
        let f = FeatureMaps {
            c3,
            c4,
            c5,
            image_size: (w, h),
            padded_size: (pw, ph),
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

    fn extract(&self, img: &RgbImage) -> Result<FeatureMaps> {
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
            c5: pool(32, Self::C5)?,
            image_size: (w, h),
            padded_size: (pw, ph),
        })
    }
}
