//! The `onnx` seeder: any hand-object segmentation model exported to ONNX that follows a small
//! contract (see `docs/seeds.md`), run by tract frame by frame.
//!
//! Contract:
//! - one input named `image`, f32 `1×3×H×W`, RGB in 0..1. `H`, `W` fixed by the model (frames
//!   are resized to them, aspect not kept) or symbolic (frames go in at the sequence's size);
//! - output `masks`: f32 `N×h×w` (or `1×N×h×w`) logits over the whole input image, > 0 = object;
//!   any `h×w` (resized bilinearly to the frame); `N` may be 0;
//! - output `scores`: f32 `N` (or `1×N`), 0..1;
//! - optional output `hand`: f32 `N` (or `1×N`), the hand holding each object: < 0.5 the
//!   person's left, ≥ 0.5 right, negative = unknown;
//! - optional output `hand_boxes`: f32 `K×4` (or `1×K×4`), every hand seen, `x0 y0 x1 y1` in
//!   input pixels.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail, ensure};
use image::RgbImage;
use tract_onnx::prelude::*;
use tract_onnx::tract_hir::infer::Factoid;

use super::frames::SeedVideo;
use super::{Seed, SeedSet};
use crate::models::imgops;
use crate::primitives::{BBox, Mask, Side};
use crate::sodc::track::HandBox;
use crate::util;

pub const INPUT: &str = "image";
pub const MASKS: &str = "masks";
pub const SCORES: &str = "scores";
pub const HAND: &str = "hand";
pub const HAND_BOXES: &str = "hand_boxes";

/// A loaded contract model, planned for one frame size.
pub struct OnnxSeeder {
    plan: crate::models::runtime::Plan,
    path: PathBuf,
    sha256: String,
    /// Model input size (width, height).
    input: (u32, u32),
    /// Frame size the seeds are made at.
    frame: (u32, u32),
    has_hand: bool,
    has_hand_boxes: bool,
    /// Masks with a lower score are dropped.
    pub min_score: f32,
}

fn tract_err(e: anyhow::Error) -> anyhow::Error {
    anyhow!("{e:?}")
}

impl OnnxSeeder {
    /// Load `path` and check it against the contract, for frames of `frame_w × frame_h`.
    pub fn load(path: &Path, frame_w: u32, frame_h: u32, min_score: f32) -> Result<Self> {
        let ctx = || format!("ONNX seeder model {}", path.display());
        let mut model = tract_onnx::onnx()
            .model_for_path(path)
            .map_err(tract_err)
            .with_context(ctx)?;
        let inputs = model.input_outlets().map_err(tract_err)?.to_vec();
        let input_names: Vec<String> = inputs
            .iter()
            .map(|o| model.node(o.node).name.clone())
            .collect();
        ensure!(
            input_names == [INPUT],
            "{}: the contract wants one input named `{INPUT}`, the model has {input_names:?}",
            ctx()
        );
        let fact = model.input_fact(0).map_err(tract_err)?.clone();
        let (iw, ih) = input_size(&fact, frame_w, frame_h).with_context(ctx)?;
        let outputs = model.output_outlets().map_err(tract_err)?.to_vec();
        let output_names: Vec<String> = outputs
            .iter()
            .map(|o| {
                model
                    .outlet_label(*o)
                    .map(str::to_string)
                    .unwrap_or_else(|| model.node(o.node).name.clone())
            })
            .collect();
        for need in [MASKS, SCORES] {
            ensure!(
                output_names.iter().any(|n| n == need),
                "{}: the contract wants an output named `{need}`; the model's outputs are \
                 {output_names:?}",
                ctx()
            );
        }
        let has_hand = output_names.iter().any(|n| n == HAND);
        let has_hand_boxes = output_names.iter().any(|n| n == HAND_BOXES);
        let mut wanted = vec![MASKS, SCORES];
        if has_hand {
            wanted.push(HAND);
        }
        if has_hand_boxes {
            wanted.push(HAND_BOXES);
        }
        model = model
            .with_input_fact(0, f32::fact([1, 3, ih as usize, iw as usize]).into())
            .map_err(tract_err)
            .with_context(ctx)?
            .with_outputs_by_name(&wanted)
            .map_err(tract_err)
            .with_context(ctx)?;
        let plan = model
            .into_optimized()
            .and_then(|m| m.into_runnable())
            .map_err(tract_err)
            .with_context(|| format!("{}: planning for a 1×3×{ih}×{iw} input", ctx()))?;
        Ok(Self {
            plan,
            path: path.to_path_buf(),
            sha256: util::sha256_file(path)?,
            input: (iw, ih),
            frame: (frame_w, frame_h),
            has_hand,
            has_hand_boxes,
            min_score,
        })
    }

    pub fn input_size(&self) -> (u32, u32) {
        self.input
    }

    pub fn producer(&self) -> String {
        let name = self
            .path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        format!("onnx:{name} (showtell {})", env!("CARGO_PKG_VERSION"))
    }

    /// Seeds of one frame (masks at the frame size) and the hand boxes the model reports.
    pub fn run_frame(&self, frame: u32, img: &RgbImage) -> Result<(Vec<Seed>, Vec<HandBox>)> {
        ensure!(
            img.dimensions() == self.frame,
            "frame {frame} is {:?}, the seeder was planned for {:?}",
            img.dimensions(),
            self.frame
        );
        let (iw, ih) = self.input;
        let x = imgops::resize_rgb(img, iw, ih);
        let t = imgops::nchw_padded(&x, iw as usize, ih as usize, |_, v| v as f32 / 255.0);
        let outs = self
            .plan
            .run(tvec![t.into_tvalue()])
            .map_err(tract_err)
            .with_context(|| format!("running {} on frame {frame}", self.path.display()))?;
        let outs: Vec<Tensor> = outs.into_iter().map(|v| v.into_tensor()).collect();
        let masks = as_f32(&outs[0], MASKS)?;
        let mshape = squeeze_batch(outs[0].shape(), 3);
        ensure!(
            mshape.len() == 3,
            "output `{MASKS}` has shape {:?}, the contract wants N×h×w (or 1×N×h×w)",
            outs[0].shape()
        );
        let (n, mh, mw) = (mshape[0], mshape[1], mshape[2]);
        ensure!(
            n == 0 || (mh > 0 && mw > 0),
            "output `{MASKS}` has empty masks"
        );
        let scores = as_f32(&outs[1], SCORES)?;
        ensure!(
            squeeze_batch(outs[1].shape(), 1).len() == 1 && scores.len() == n,
            "output `{SCORES}` has shape {:?}, the contract wants N = {n} scores (one per mask)",
            outs[1].shape()
        );
        let mut k = 2;
        let hand = if self.has_hand {
            let h = as_f32(&outs[k], HAND)?;
            ensure!(
                h.len() == n,
                "output `{HAND}` has {} values for {n} masks",
                h.len()
            );
            k += 1;
            Some(h)
        } else {
            None
        };
        let (fw, fh) = self.frame;
        let mut seeds = Vec::new();
        for i in 0..n {
            let s = scores[i];
            ensure!(
                s.is_finite(),
                "output `{SCORES}`[{i}] is not finite on frame {frame}"
            );
            if s < self.min_score {
                continue;
            }
            let logits = &masks[i * mh * mw..(i + 1) * mh * mw];
            ensure!(
                logits.iter().all(|v| !v.is_nan()),
                "output `{MASKS}`[{i}] holds NaN on frame {frame}"
            );
            let up = imgops::resize_f32(logits, mw, mh, fw as usize, fh as usize);
            let mask = Mask::from_fn(fw, fh, |x, y| up[(y * fw + x) as usize] > 0.0);
            let Some(bbox) = mask.bbox() else { continue };
            let side = hand.and_then(|h| match h[i] {
                v if v < 0.0 || !v.is_finite() => None,
                v if v < 0.5 => Some(Side::Left),
                _ => Some(Side::Right),
            });
            seeds.push(Seed {
                frame,
                hand: side,
                score: s,
                bbox,
                mask: Some(mask.to_coco()),
            });
        }
        let mut hands = Vec::new();
        if self.has_hand_boxes {
            let b = as_f32(&outs[k], HAND_BOXES)?;
            let shape = squeeze_batch(outs[k].shape(), 2);
            ensure!(
                shape.len() == 2 && shape[1] == 4,
                "output `{HAND_BOXES}` has shape {:?}, the contract wants K×4",
                outs[k].shape()
            );
            let (sx, sy) = (fw as f32 / iw as f32, fh as f32 / ih as f32);
            for (j, c) in b.chunks(4).enumerate() {
                let bb = BBox::new(c[0], c[1], c[2], c[3]).scale(sx, sy);
                ensure!(
                    bb.is_finite(),
                    "output `{HAND_BOXES}`[{j}] is not finite on frame {frame}"
                );
                hands.push(HandBox {
                    frame,
                    side: None,
                    bbox: bb.clamp(fw as f32, fh as f32),
                });
            }
        }
        Ok((seeds, hands))
    }

    /// Every frame of `video`.
    pub fn run(&self, video: &SeedVideo) -> Result<SeedSet> {
        let pb = util::progress(video.len() as u64, "onnx");
        let mut seeds = Vec::new();
        let mut hands = Vec::new();
        for f in video.frames()? {
            let (pos, img) = f?;
            let (s, h) = self.run_frame(pos, &img)?;
            seeds.extend(s);
            hands.extend(h);
            pb.inc(1);
        }
        pb.finish_and_clear();
        let mut set = SeedSet::new(video.video.clone(), self.producer(), seeds);
        set.hands = hands;
        set.sampling = Some(video.sampling.clone());
        set.inputs
            .insert(format!("onnx:{}", self.path.display()), self.sha256.clone());
        set.validate()?;
        Ok(set)
    }
}

/// The model's input size: concrete dims must be `1×3×H×W`; symbolic H, W take the frame's.
fn input_size(fact: &InferenceFact, frame_w: u32, frame_h: u32) -> Result<(u32, u32)> {
    if let Some(dt) = fact.datum_type.concretize() {
        ensure!(
            dt == f32::datum_type(),
            "input `{INPUT}` is {dt:?}, the contract wants f32"
        );
    }
    let Some(rank) = fact.shape.rank().concretize() else {
        return Ok((frame_w, frame_h));
    };
    ensure!(
        rank == 4,
        "input `{INPUT}` has rank {rank} ({}), the contract wants 1×3×H×W",
        fact.format_dt_shape()
    );
    let dim = |i: usize| -> Option<i64> {
        fact.shape
            .dim(i)
            .and_then(|d| d.concretize())
            .and_then(|d| d.to_i64().ok())
    };
    if let Some(b) = dim(0) {
        ensure!(
            b == 1,
            "input `{INPUT}` has batch {b}, the contract wants 1"
        );
    }
    match dim(1) {
        Some(3) | None => {}
        Some(c) => bail!(
            "input `{INPUT}` has {c} channels ({}), the contract wants 3 (RGB)",
            fact.format_dt_shape()
        ),
    }
    Ok(match (dim(3), dim(2)) {
        (Some(w), Some(h)) if w > 0 && h > 0 => (w as u32, h as u32),
        _ => (frame_w, frame_h),
    })
}

fn as_f32<'a>(t: &'a Tensor, name: &str) -> Result<&'a [f32]> {
    ensure!(
        t.datum_type() == f32::datum_type(),
        "output `{name}` is {:?}, the contract wants f32",
        t.datum_type()
    );
    crate::models::runtime::floats(t).with_context(|| format!("output `{name}`"))
}

/// Drop a leading batch dimension of 1 when the shape has one more than `rank` dims.
fn squeeze_batch(shape: &[usize], rank: usize) -> Vec<usize> {
    if shape.len() == rank + 1 && shape[0] == 1 {
        shape[1..].to_vec()
    } else {
        shape.to_vec()
    }
}
