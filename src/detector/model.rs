//! The trainable head: a one-level neck over c3/c4/c5, the RPN, and the RoI box head.
//!
//! Everything trained here is a matrix product over cached frozen features (candle's convolution
//! backward is slow, DESIGN.md): the neck's 1×1 convolutions are products over `[H·W, C]`
//! matrices, c3 enters through a lossless 2×2 space-to-depth so it lives on the stride-16 grid,
//! c5 is projected at its own resolution and then upsampled (the two commute for a 1×1 conv, so
//! this is 4× cheaper than upsampling first), and the RPN's 3×3 conv is an im2col product. RoIs
//! are pooled from a thin linear reduction of the neck so the first FC layer stays small.

use std::borrow::Cow;

use candle_core::{D, DType, Device, Tensor, Var};
use image::{RgbImage, imageops};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use super::anchors::AnchorSpec;
use super::backbone::FeatureMaps;
use super::const_matmul::const_lhs_matmul;
use super::roi_align::{Roi, RoiAlignParams, roi_align};

/// Region-proposal settings (torchvision's defaults unless noted).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RpnParams {
    pub fg_iou: f32,
    pub bg_iou: f32,
    pub batch_per_image: usize,
    pub positive_fraction: f32,
    /// 1000 / 300 rather than torchvision's 2000 / 2000: scenes hold a handful of objects, the
    /// RoI sampler draws 128 per image from these anyway, and proposal NMS is the dearest
    /// non-matrix step of a training step.
    pub pre_nms_train: usize,
    pub post_nms_train: usize,
    pub pre_nms_test: usize,
    /// 100 rather than 1000: keeps the RoI head at a few ms per frame.
    pub post_nms_test: usize,
    pub nms: f32,
    pub min_size: f32,
}

impl Default for RpnParams {
    fn default() -> Self {
        Self {
            fg_iou: 0.7,
            bg_iou: 0.3,
            batch_per_image: 256,
            positive_fraction: 0.5,
            pre_nms_train: 1000,
            post_nms_train: 300,
            pre_nms_test: 1000,
            post_nms_test: 100,
            nms: 0.7,
            min_size: 1e-3,
        }
    }
}

/// RoI-head settings (torchvision's defaults, except 128 sampled RoIs per image).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RoiHeadParams {
    pub fg_iou: f32,
    pub bg_iou: f32,
    pub batch_per_image: usize,
    pub positive_fraction: f32,
    pub score_thresh: f32,
    pub nms: f32,
    pub detections_per_image: usize,
    pub min_size: f32,
}

impl Default for RoiHeadParams {
    fn default() -> Self {
        Self {
            fg_iou: 0.5,
            bg_iou: 0.5,
            batch_per_image: 128,
            positive_fraction: 0.25,
            score_thresh: 0.05,
            nms: 0.5,
            detections_per_image: 100,
            min_size: 1e-2,
        }
    }
}

/// Architecture and box-sampling settings; stored in `model.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HeadConfig {
    pub c3_channels: usize,
    pub c4_channels: usize,
    pub c5_channels: usize,
    /// Whether the neck reads c5. Off by default: cutting the backbone at c4 removes about 37 %
    /// of its multiply-adds at 640×480, and on the synthetic benchmarks the head did as well
    /// without it (see the module's report in issue 6).
    pub use_c5: bool,
    pub neck_channels: usize,
    pub rpn_channels: usize,
    /// Channels of the thin map the RoIs are pooled from (a linear 1×1 reduction of the neck,
    /// as in Light-Head R-CNN): the first FC layer's input shrinks by `neck / roi`.
    pub roi_channels: usize,
    pub fc_dim: usize,
    /// Object classes, not counting the background.
    pub num_classes: usize,
    /// Stride of the neck's map in input pixels.
    pub stride: usize,
    /// Frames are resized by this factor before the backbone (boxes are mapped back), so the
    /// backbone — nine tenths of a detection's time — costs about its square. Models written
    /// before this field existed ran at full size.
    #[serde(default = "full_size")]
    pub input_scale: f32,
    pub anchors: AnchorSpec,
    pub roi_align: RoiAlignParams,
    pub rpn: RpnParams,
    pub roi_head: RoiHeadParams,
}

fn full_size() -> f32 {
    1.0
}

impl HeadConfig {
    /// The frame the backbone sees: `img` resized by [`Self::input_scale`] (borrowed as is at
    /// scale 1). Training and detection both call this, so they resample frames the same way.
    pub fn backbone_input<'a>(&self, img: &'a RgbImage) -> Cow<'a, RgbImage> {
        let side = |v: u32| ((v as f32 * self.input_scale).round() as u32).max(1);
        let (w, h) = (side(img.width()), side(img.height()));
        if (w, h) == img.dimensions() {
            Cow::Borrowed(img)
        } else {
            Cow::Owned(imageops::resize(img, w, h, imageops::FilterType::Triangle))
        }
    }

    /// The default head for a backbone with these channel counts.
    pub fn new(c3: usize, c4: usize, c5: usize, num_classes: usize) -> Self {
        Self {
            c3_channels: c3,
            c4_channels: c4,
            c5_channels: c5,
            use_c5: false,
            neck_channels: 128,
            rpn_channels: 64,
            // 128 / 512 scored the same on issue 6's test scenes over three seeds (mean mAP@.5
            // 0.684 against 0.681) at 15 % more training time.
            roi_channels: 64,
            fc_dim: 256,
            num_classes,
            stride: 16,
            input_scale: 1.0,
            anchors: AnchorSpec::default(),
            roi_align: RoiAlignParams::detector(1.0 / 16.0),
            rpn: RpnParams::default(),
            roi_head: RoiHeadParams::default(),
        }
    }

    /// Channels of the stride-16 neck input: c4 plus c3 folded 2×2 into depth.
    pub fn x4_channels(&self) -> usize {
        self.c4_channels + 4 * self.c3_channels
    }

    /// Every parameter's name and shape, in a fixed order (the checkpoint's schema).
    pub fn param_shapes(&self) -> Vec<(&'static str, Vec<usize>)> {
        let (d, r, f) = (self.neck_channels, self.rpn_channels, self.fc_dim);
        let dr = self.roi_channels;
        let a = self.anchors.per_cell();
        let k1 = self.num_classes + 1;
        let bins = self.roi_align.out_h * self.roi_align.out_w;
        let mut v = vec![
            ("neck.c4.weight", vec![self.x4_channels(), d]),
            ("neck.c4.bias", vec![d]),
        ];
        if self.use_c5 {
            v.push(("neck.c5.weight", vec![self.c5_channels, d]));
            v.push(("neck.c5.bias", vec![d]));
        }
        v.extend([
            ("rpn.conv.weight", vec![9 * d, r]),
            ("rpn.conv.bias", vec![r]),
            ("rpn.cls.weight", vec![r, a]),
            ("rpn.cls.bias", vec![a]),
            ("rpn.box.weight", vec![r, 4 * a]),
            ("rpn.box.bias", vec![4 * a]),
            ("roi.reduce.weight", vec![d, dr]),
            ("roi.reduce.bias", vec![dr]),
            ("roi.fc6.weight", vec![bins * dr, f]),
            ("roi.fc6.bias", vec![f]),
            ("roi.fc7.weight", vec![f, f]),
            ("roi.fc7.bias", vec![f]),
            ("roi.cls.weight", vec![f, k1]),
            ("roi.cls.bias", vec![k1]),
            ("roi.box.weight", vec![f, 4 * k1]),
            ("roi.box.bias", vec![4 * k1]),
        ]);
        v
    }

    pub fn num_params(&self) -> usize {
        self.param_shapes()
            .iter()
            .map(|(_, s)| s.iter().product::<usize>())
            .sum()
    }
}

/// Frozen features rearranged for the neck: `x4` is `[h4·w4, c4 + 4·c3]`, `x5` `[h5·w5, c5]`
/// (empty when the head does not read c5), both row-major over the grid (channels last).
#[derive(Clone, Debug)]
pub struct NeckInput {
    pub h4: usize,
    pub w4: usize,
    pub x4: Vec<f32>,
    pub x5: Vec<f32>,
    /// The unpadded image (width, height): proposals are clipped to it.
    pub image_size: (u32, u32),
}

impl NeckInput {
    pub fn from_features(f: &FeatureMaps) -> anyhow::Result<Self> {
        let (c3, c4) = (&f.c3, &f.c4);
        anyhow::ensure!(
            c3.height == 2 * c4.height && c3.width == 2 * c4.width,
            "feature maps do not nest 2:1 (c3 {}×{}, c4 {}×{})",
            c3.height,
            c3.width,
            c4.height,
            c4.width,
        );
        if let Some(c5) = &f.c5 {
            anyhow::ensure!(
                c4.height == 2 * c5.height && c4.width == 2 * c5.width,
                "feature maps do not nest 2:1 (c4 {}×{}, c5 {}×{})",
                c4.height,
                c4.width,
                c5.height,
                c5.width
            );
        }
        let (h4, w4) = (c4.height, c4.width);
        let cin = c4.channels + 4 * c3.channels;
        let mut x4 = vec![0f32; h4 * w4 * cin];
        let (p4, p3) = (h4 * w4, c3.height * c3.width);
        for y in 0..h4 {
            for x in 0..w4 {
                let row = &mut x4[(y * w4 + x) * cin..][..cin];
                for (c, v) in row[..c4.channels].iter_mut().enumerate() {
                    *v = c4.data[c * p4 + y * w4 + x];
                }
                for (q, (dy, dx)) in [(0, 0), (0, 1), (1, 0), (1, 1)].into_iter().enumerate() {
                    let pix = (2 * y + dy) * c3.width + 2 * x + dx;
                    let base = c4.channels + q * c3.channels;
                    for (c, v) in row[base..base + c3.channels].iter_mut().enumerate() {
                        *v = c3.data[c * p3 + pix];
                    }
                }
            }
        }
        let mut x5 = Vec::new();
        if let Some(c5) = &f.c5 {
            let p5 = c5.height * c5.width;
            x5 = vec![0f32; p5 * c5.channels];
            for c in 0..c5.channels {
                for i in 0..p5 {
                    x5[i * c5.channels + c] = c5.data[c * p5 + i];
                }
            }
        }
        Ok(Self {
            h4,
            w4,
            x4,
            x5,
            image_size: f.image_size,
        })
    }

    /// Padded input size (height, width) the maps were computed on.
    pub fn padded_hw(&self, stride: usize) -> (usize, usize) {
        (self.h4 * stride, self.w4 * stride)
    }
}

/// The head's parameters as tensors (plain for inference, `Var`-backed for training).
#[derive(Clone, Debug)]
pub struct Head {
    pub config: HeadConfig,
    /// In [`HeadConfig::param_shapes`] order.
    pub tensors: Vec<Tensor>,
}

/// Position of every parameter in [`Head::tensors`] (the schema depends on `use_c5`).
fn index_of(config: &HeadConfig, name: &str) -> usize {
    config
        .param_shapes()
        .iter()
        .position(|(n, _)| *n == name)
        .unwrap_or(usize::MAX)
}

/// Outputs of the neck and RPN for one image.
pub struct RpnOut {
    /// `[1, h4, w4, roi_channels]`: the thin map RoIs are pooled from.
    pub features: Tensor,
    /// `[h4·w4·A]` objectness logits, cell-major then anchor (the anchor-grid order).
    pub objectness: Tensor,
    /// `[h4·w4·A, 4]`
    pub deltas: Tensor,
}

impl Head {
    /// Fresh parameters from `seed`: He-normal for layers followed by ReLU, N(0, 0.01) for the
    /// RPN and class outputs and N(0, 0.001) for the RoI box output (Detectron's choice), zero
    /// biases. Seeded here because candle's own initialisers draw from an unseeded RNG.
    pub fn init(config: &HeadConfig, seed: u64) -> candle_core::Result<Self> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut tensors = Vec::new();
        for (name, shape) in config.param_shapes() {
            let n: usize = shape.iter().product();
            let std = if name.ends_with(".bias") {
                0.0
            } else if name.starts_with("rpn.cls")
                || name.starts_with("rpn.box")
                || name == "roi.cls.weight"
            {
                0.01
            } else if name == "roi.box.weight" {
                0.001
            } else {
                (2.0 / shape[0] as f32).sqrt()
            };
            let data: Vec<f32> = if std == 0.0 {
                vec![0.0; n]
            } else {
                let dist = Normal::new(0.0f32, std)
                    .map_err(|e| candle_core::Error::Msg(format!("init {name}: {e}")))?;
                (0..n).map(|_| dist.sample(&mut rng)).collect()
            };
            tensors.push(Tensor::from_vec(data, shape, &Device::Cpu)?);
        }
        Ok(Self {
            config: config.clone(),
            tensors,
        })
    }

    /// Build from named tensors, checking every name and shape against the config.
    pub fn from_named(
        config: &HeadConfig,
        mut named: std::collections::HashMap<String, Tensor>,
    ) -> anyhow::Result<Self> {
        let mut tensors = Vec::new();
        for (name, shape) in config.param_shapes() {
            let t = named
                .remove(name)
                .ok_or_else(|| anyhow::anyhow!("weights have no tensor `{name}`"))?;
            anyhow::ensure!(
                t.dims() == shape.as_slice(),
                "tensor `{name}` has shape {:?}, the model config expects {shape:?}",
                t.dims()
            );
            anyhow::ensure!(
                t.dtype() == DType::F32,
                "tensor `{name}` is {:?}, expected f32",
                t.dtype()
            );
            tensors.push(t);
        }
        if let Some(extra) = named.keys().next() {
            anyhow::bail!("weights have an unexpected tensor `{extra}`");
        }
        Ok(Self {
            config: config.clone(),
            tensors,
        })
    }

    pub fn named(&self) -> Vec<(&'static str, &Tensor)> {
        self.config
            .param_shapes()
            .into_iter()
            .map(|(n, _)| n)
            .zip(self.tensors.iter())
            .collect()
    }

    /// Turn the parameters into trainable variables, and a head that reads them.
    pub fn into_vars(self) -> candle_core::Result<(Self, Vec<Var>)> {
        let vars: Vec<Var> = self
            .tensors
            .iter()
            .map(Var::from_tensor)
            .collect::<candle_core::Result<_>>()?;
        let tensors = vars.iter().map(|v| v.as_tensor().clone()).collect();
        Ok((
            Self {
                config: self.config,
                tensors,
            },
            vars,
        ))
    }

    /// The parameter `name`; every name used by the forward passes is in the schema of the
    /// config the head was built from (checked by `Head::from_named` / `Head::init`).
    fn p(&self, name: &str) -> candle_core::Result<&Tensor> {
        self.tensors
            .get(index_of(&self.config, name))
            .ok_or_else(|| candle_core::Error::Msg(format!("head has no parameter `{name}`")))
    }

    /// Neck and RPN on one image's frozen features.
    pub fn rpn_forward(
        &self,
        x4: &Tensor,
        x5: Option<&Tensor>,
        h4: usize,
        w4: usize,
    ) -> candle_core::Result<RpnOut> {
        let d = self.config.neck_channels;
        let (h5, w5) = (h4 / 2, w4 / 2);
        let l4 = const_lhs_matmul(x4, self.p("neck.c4.weight")?)?
            .broadcast_add(self.p("neck.c4.bias")?)?
            .reshape((h4, w4, d))?;
        let p = match x5 {
            Some(x5) if self.config.use_c5 => {
                let l5 = const_lhs_matmul(x5, self.p("neck.c5.weight")?)?
                    .broadcast_add(self.p("neck.c5.bias")?)?;
                let up5 = l5
                    .reshape((h5, 1, w5, 1, d))?
                    .broadcast_as((h5, 2, w5, 2, d))?
                    .reshape((h4, w4, d))?;
                (l4 + up5)?.relu()?
            }
            None if !self.config.use_c5 => l4.relu()?,
            _ => {
                return Err(candle_core::Error::Msg(
                    "neck input and head disagree on c5".into(),
                ));
            }
        };
        // 3×3 conv, padding 1, as an im2col product.
        let im2col = super::im2col::im2col3x3(&p)?;
        let t = im2col
            .matmul(self.p("rpn.conv.weight")?)?
            .broadcast_add(self.p("rpn.conv.bias")?)?
            .relu()?;
        let a = self.config.anchors.per_cell();
        let objectness = t
            .matmul(self.p("rpn.cls.weight")?)?
            .broadcast_add(self.p("rpn.cls.bias")?)?
            .reshape(h4 * w4 * a)?;
        let deltas = t
            .matmul(self.p("rpn.box.weight")?)?
            .broadcast_add(self.p("rpn.box.bias")?)?
            .reshape((h4 * w4 * a, 4))?;
        let dr = self.config.roi_channels;
        let thin = p
            .reshape((h4 * w4, d))?
            .matmul(self.p("roi.reduce.weight")?)?
            .broadcast_add(self.p("roi.reduce.bias")?)?
            .reshape((1, h4, w4, dr))?;
        Ok(RpnOut {
            features: thin,
            objectness,
            deltas,
        })
    }

    /// RoIAlign features `[R, PH, PW, D]` (any R) → class logits `[R, K+1]`, deltas `[R, 4(K+1)]`.
    pub fn box_head(&self, pooled: &Tensor) -> candle_core::Result<(Tensor, Tensor)> {
        let r = pooled.dim(0)?;
        let x = pooled.reshape((r, ()))?;
        let fc = |x: &Tensor, w: &str, b: &str| -> candle_core::Result<Tensor> {
            x.matmul(self.p(w)?)?.broadcast_add(self.p(b)?)
        };
        let x = fc(&x, "roi.fc6.weight", "roi.fc6.bias")?.relu()?;
        let x = fc(&x, "roi.fc7.weight", "roi.fc7.bias")?.relu()?;
        let cls = fc(&x, "roi.cls.weight", "roi.cls.bias")?;
        let boxes = fc(&x, "roi.box.weight", "roi.box.bias")?;
        Ok((cls, boxes))
    }

    /// RoIAlign on one image's neck features.
    pub fn pool(&self, features: &Tensor, rois: &[Roi]) -> candle_core::Result<Tensor> {
        roi_align(features, rois, self.config.roi_align)
    }
}

/// Numerically stable binary cross-entropy with logits, mean over elements:
/// `max(x, 0) − x·t + log(1 + e^{−|x|})`.
pub fn bce_with_logits(logits: &Tensor, targets: &Tensor) -> candle_core::Result<Tensor> {
    let pos = logits.relu()?;
    let xt = (logits * targets)?;
    let soft = (logits.abs()?.neg()?.exp()? + 1.0)?.log()?;
    ((pos - xt)? + soft)?.mean_all()
}

/// Smooth-L1 (Huber) loss summed over elements, torchvision's `beta` form:
/// `0.5·m²/β + (|d| − m)` with `m = min(|d|, β)`, which is differentiable everywhere.
pub fn smooth_l1_sum(pred: &Tensor, target: &Tensor, beta: f64) -> candle_core::Result<Tensor> {
    let a = (pred - target)?.abs()?;
    let m = a.clamp(0.0, beta)?;
    let quad = (m.sqr()? * (0.5 / beta))?;
    (quad + (a - m)?)?.sum_all()
}

/// Cross-entropy over rows of `logits` with integer `labels`, mean over rows.
pub fn cross_entropy(logits: &Tensor, labels: &Tensor) -> candle_core::Result<Tensor> {
    let logp = candle_nn::ops::log_softmax(logits, D::Minus1)?;
    let picked = logp.gather(&labels.unsqueeze(1)?, 1)?;
    picked.neg()?.mean_all()
}
