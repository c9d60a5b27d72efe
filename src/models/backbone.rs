//! EfficientNet-Lite0 backbone: stride-8/16/32 feature maps for the detector, logits for checks.
//!
//! One optimised tract plan per input size (kept in a small cache) so repeated frames of a video
//! reuse it; the plan is cut at the requested outputs so `features` never computes the
//! classifier.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

use anyhow::{Context, Result, ensure};
use image::RgbImage;

use super::effnet_native::{self, NativeC4};
use super::runtime::{self, Plan};
use super::{ModelId, ModelPaths, imgops};

/// Input sides must be multiples of this (the c5 stride).
pub const STRIDE: usize = 32;
/// ImageNet evaluation size and centre-crop fraction (TF EfficientNet's 224 / (224 + 32)).
pub const CLASSIFY_SIZE: u32 = 224;
const CROP_FRACTION: f32 = 0.875;

/// A CHW feature map (batch 1).
#[derive(Debug, Clone)]
pub struct FeatureMap {
    pub channels: usize,
    pub height: usize,
    pub width: usize,
    pub data: Vec<f32>,
}

impl FeatureMap {
    pub fn at(&self, c: usize, y: usize, x: usize) -> f32 {
        self.data[(c * self.height + y) * self.width + x]
    }
}

/// c3 (stride 8, 40 ch), c4 (stride 16, 112 ch), c5 (stride 32, 1280 ch) of one image.
#[derive(Debug, Clone)]
pub struct Features {
    pub c3: FeatureMap,
    pub c4: FeatureMap,
    pub c5: FeatureMap,
    /// The image size, and the padded size the network saw (image at the top-left).
    pub image_size: (u32, u32),
    pub padded_size: (u32, u32),
}

/// c3 and c4 of one image, from a plan cut at c4 (see [`Backbone::features_c4`]).
#[derive(Debug, Clone)]
pub struct FeaturesC4 {
    pub c3: FeatureMap,
    pub c4: FeatureMap,
    pub image_size: (u32, u32),
    pub padded_size: (u32, u32),
}

/// Which outputs a cached plan computes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
enum Cut {
    Logits,
    C3C4C5,
    C3C4,
}

pub struct Backbone {
    path: PathBuf,
    plans: Mutex<HashMap<(usize, usize, Cut), Plan>>,
    /// The c3/c4 cut run natively (built on first use; any input size).
    native: OnceLock<NativeC4>,
    /// Held while `native` is built, so threads that all ask first (training's feature workers)
    /// parse the model once, not once each.
    native_init: Mutex<()>,
}

impl Backbone {
    pub fn load(paths: &ModelPaths) -> Result<Self> {
        Self::from_file(&paths.onnx(ModelId::EfficientNetLite0)?)
    }

    pub fn from_file(path: &Path) -> Result<Self> {
        ensure!(
            path.exists(),
            "{} not found (run `showtell models fetch`)",
            path.display()
        );
        Ok(Self {
            path: path.to_path_buf(),
            plans: Mutex::new(HashMap::new()),
            native: OnceLock::new(),
            native_init: Mutex::new(()),
        })
    }

    fn plan(&self, h: usize, w: usize, cut: Cut) -> Result<Plan> {
        let mut plans = self
            .plans
            .lock()
            .map_err(|_| anyhow::anyhow!("backbone plan cache poisoned"))?;
        if let Some(p) = plans.get(&(h, w, cut)) {
            return Ok(p.clone());
        }
        let outs: &[&str] = match cut {
            Cut::Logits => &["logits"],
            Cut::C3C4C5 => &["c3", "c4", "c5"],
            Cut::C3C4 => &["c3", "c4"],
        };
        let p = runtime::load_onnx(&self.path, &[&[1, 3, h, w]], Some(outs))?;
        if plans.len() >= 8 {
            plans.clear();
        }
        plans.insert((h, w, cut), p.clone());
        Ok(p)
    }

    /// c3 and c4 only: the stride-32 stages and the 1280-channel head conv (about 37 % of the
    /// multiply-adds at 640×480) are never run. For heads that do not read c5. Runs the native
    /// channels-last path (`effnet_native`; `cargo bench --bench backbone`: about 2× faster
    /// than tract on 2 cores, outputs within 1e-5 of the largest activation); rayon's pool
    /// sets its threads.
    pub fn features_c4(&self, img: &RgbImage) -> Result<FeaturesC4> {
        let (w, h, pw, ph) = padded(img)?;
        let (c3, c4) = self
            .native()?
            .run(effnet_native::image_hwc(img, pw, ph, normalise))?;
        let map = |m: effnet_native::Hwc| FeatureMap {
            channels: m.c,
            height: m.h,
            width: m.w,
            data: m.to_chw(),
        };
        check_c4(map(c3), map(c4), w, h, pw, ph)
    }

    /// Per-layer wall times of the native c3/c4 cut on `img` (the benchmark's split).
    pub fn profile_c4(&self, img: &RgbImage) -> Result<Vec<effnet_native::LayerTime>> {
        let (_, _, pw, ph) = padded(img)?;
        let image = effnet_native::image_hwc(img, pw, ph, normalise);
        Ok(self.native()?.run_profiled(image)?.2)
    }

    fn native(&self) -> Result<&NativeC4> {
        if let Some(n) = self.native.get() {
            return Ok(n);
        }
        let _building = self
            .native_init
            .lock()
            .map_err(|_| anyhow::anyhow!("backbone native-runner lock poisoned"))?;
        if let Some(n) = self.native.get() {
            return Ok(n);
        }
        let n = NativeC4::from_file(&self.path)?;
        Ok(self.native.get_or_init(|| n))
    }

    /// [`Self::features_c4`] computed by tract: the reference the native path is tested and
    /// benchmarked against. tract's threads follow [`runtime::set_threads`].
    pub fn features_c4_tract(&self, img: &RgbImage) -> Result<FeaturesC4> {
        let (w, h, pw, ph) = padded(img)?;
        let input = imgops::nchw_padded(img, pw, ph, |_, v| normalise(v));
        let plan = self.plan(ph, pw, Cut::C3C4)?;
        let outs = runtime::run(&plan, vec![input])?;
        ensure!(outs.len() == 2, "backbone returned {} outputs", outs.len());
        check_c4(to_map(&outs[0])?, to_map(&outs[1])?, w, h, pw, ph)
    }

    /// Feature maps of `img`, zero-padded (in normalised space) right/bottom to multiples of 32.
    pub fn features(&self, img: &RgbImage) -> Result<Features> {
        let (w, h) = (img.width() as usize, img.height() as usize);
        ensure!(w > 0 && h > 0, "empty image");
        let pw = w.div_ceil(STRIDE) * STRIDE;
        let ph = h.div_ceil(STRIDE) * STRIDE;
        let input = imgops::nchw_padded(img, pw, ph, |_, v| normalise(v));
        let plan = self.plan(ph, pw, Cut::C3C4C5)?;
        let outs = runtime::run(&plan, vec![input])?;
        ensure!(outs.len() == 3, "backbone returned {} outputs", outs.len());
        let maps: Vec<FeatureMap> = outs.iter().map(to_map).collect::<Result<_>>()?;
        let mut it = maps.into_iter();
        let (c3, c4, c5) = match (it.next(), it.next(), it.next()) {
            (Some(a), Some(b), Some(c)) => (a, b, c),
            _ => anyhow::bail!("backbone outputs missing"),
        };
        ensure!(
            c3.channels == 40 && c4.channels == 112 && c5.channels == 1280,
            "unexpected channel counts {} {} {}",
            c3.channels,
            c4.channels,
            c5.channels
        );
        Ok(Features {
            c3,
            c4,
            c5,
            image_size: (w as u32, h as u32),
            padded_size: (pw as u32, ph as u32),
        })
    }

    /// ImageNet-1k logits of the centre crop of `img`, resized to 224×224.
    pub fn classify(&self, img: &RgbImage) -> Result<Vec<f32>> {
        let (w, h) = (img.width(), img.height());
        ensure!(w > 0 && h > 0, "empty image");
        let side = ((w.min(h) as f32) * CROP_FRACTION).round().max(1.0) as u32;
        let crop =
            image::imageops::crop_imm(img, (w - side) / 2, (h - side) / 2, side, side).to_image();
        let x = imgops::resize_rgb(&crop, CLASSIFY_SIZE, CLASSIFY_SIZE);
        let s = CLASSIFY_SIZE as usize;
        let input = imgops::nchw_padded(&x, s, s, |_, v| normalise(v));
        let outs = runtime::run(&self.plan(s, s, Cut::Logits)?, vec![input])?;
        let logits = runtime::floats(outs.first().context("no logits")?)?;
        ensure!(logits.len() == 1000, "{} logits", logits.len());
        Ok(logits.to_vec())
    }
}

/// Image size and its padding to multiples of [`STRIDE`].
fn padded(img: &RgbImage) -> Result<(usize, usize, usize, usize)> {
    let (w, h) = (img.width() as usize, img.height() as usize);
    ensure!(w > 0 && h > 0, "empty image");
    Ok((
        w,
        h,
        w.div_ceil(STRIDE) * STRIDE,
        h.div_ceil(STRIDE) * STRIDE,
    ))
}

fn check_c4(
    c3: FeatureMap,
    c4: FeatureMap,
    w: usize,
    h: usize,
    pw: usize,
    ph: usize,
) -> Result<FeaturesC4> {
    ensure!(
        c3.channels == 40 && c4.channels == 112,
        "unexpected channel counts {} {}",
        c3.channels,
        c4.channels
    );
    ensure!(
        (c3.height, c3.width, c4.height, c4.width) == (ph / 8, pw / 8, ph / 16, pw / 16),
        "c3 {}×{} and c4 {}×{} for a {pw}×{ph} input",
        c3.width,
        c3.height,
        c4.width,
        c4.height
    );
    Ok(FeaturesC4 {
        c3,
        c4,
        image_size: (w as u32, h as u32),
        padded_size: (pw as u32, ph as u32),
    })
}

/// EfficientNet-Lite's input normalisation.
fn normalise(v: u8) -> f32 {
    (v as f32 - 127.0) / 128.0
}

fn to_map(t: &tract_onnx::prelude::Tensor) -> Result<FeatureMap> {
    let s = t.shape();
    ensure!(s.len() == 4 && s[0] == 1, "feature map of shape {s:?}");
    Ok(FeatureMap {
        channels: s[1],
        height: s[2],
        width: s[3],
        data: runtime::floats(t)?.to_vec(),
    })
}

/// Softmax probabilities of the `k` best classes, best first.
pub fn top_k(logits: &[f32], k: usize) -> Vec<(usize, f32)> {
    let m = logits.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
    let e: Vec<f32> = logits.iter().map(|v| (v - m).exp()).collect();
    let z: f32 = e.iter().sum();
    let mut idx: Vec<usize> = (0..logits.len()).collect();
    idx.sort_by(|&a, &b| logits[b].total_cmp(&logits[a]));
    idx.into_iter().take(k).map(|i| (i, e[i] / z)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn top_k_orders_and_normalises() {
        let t = top_k(&[0.0, 2.0, 1.0], 2);
        assert_eq!(t[0].0, 1);
        assert_eq!(t[1].0, 2);
        let z = 1.0 + 2f32.exp() + 1f32.exp();
        assert!((t[0].1 - 2f32.exp() / z).abs() < 1e-6);
    }

    #[test]
    fn missing_file_is_named() {
        let err = Backbone::from_file(Path::new("/nonexistent/effnet.onnx"))
            .err()
            .unwrap();
        assert!(format!("{err:#}").contains("/nonexistent/effnet.onnx"));
    }
}
