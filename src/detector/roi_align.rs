//! RoIAlign with torchvision's semantics as a candle custom op with a hand-written backward.
//!
//! Candle has no RoIAlign, and composing one from `index_select` is about 5× slower (DESIGN.md).
//! Features are channels-last (`[N, H, W, C]`) so that every bilinear tap reads and writes one
//! contiguous channel vector, which the compiler vectorises; the output is `[R, PH, PW, C]`.

use std::sync::Arc;

use candle_core::{CpuStorage, CustomOp1, Layout, Shape, Tensor};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// One region: the batch index of its feature map and its box in input-image pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Roi {
    pub batch: usize,
    pub x0: f32,
    pub y0: f32,
    pub x1: f32,
    pub y1: f32,
}

impl Roi {
    /// A box (pixel coordinates) of image `batch`.
    pub fn from_box(batch: usize, b: &crate::primitives::BBox) -> Self {
        Self {
            batch,
            x0: b.x0,
            y0: b.y0,
            x1: b.x1,
            y1: b.y1,
        }
    }
}

/// `torchvision.ops.roi_align` arguments.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RoiAlignParams {
    pub out_h: usize,
    pub out_w: usize,
    /// Feature-map cells per input pixel (1/16 for a stride-16 map).
    pub spatial_scale: f32,
    /// Samples per bin side; 0 or less means `ceil(roi size / bins)` as in torchvision.
    pub sampling_ratio: i32,
    /// Shift by half a pixel so that box corners land on pixel corners (torchvision `aligned`).
    pub aligned: bool,
}

impl RoiAlignParams {
    /// The detector's setting: 7×7 bins, 2×2 samples per bin, aligned.
    pub fn detector(spatial_scale: f32) -> Self {
        Self {
            out_h: 7,
            out_w: 7,
            spatial_scale,
            sampling_ratio: 2,
            aligned: true,
        }
    }
}

/// A bilinear tap: a pixel index into one image's `H × W` plane and its weight (already divided
/// by the bin's sample count).
#[derive(Clone, Copy)]
struct Tap {
    pixel: usize,
    weight: f32,
}

/// Taps of every bin of one RoI, bin-major; `starts[b]..starts[b + 1]` are bin `b`'s.
struct RoiTaps {
    taps: Vec<Tap>,
    starts: Vec<usize>,
}

fn roi_taps(roi: &Roi, h: usize, w: usize, p: &RoiAlignParams) -> RoiTaps {
    let offset = if p.aligned { 0.5 } else { 0.0 };
    let sx = roi.x0 * p.spatial_scale - offset;
    let sy = roi.y0 * p.spatial_scale - offset;
    let ex = roi.x1 * p.spatial_scale - offset;
    let ey = roi.y1 * p.spatial_scale - offset;
    let (mut rw, mut rh) = (ex - sx, ey - sy);
    if !p.aligned {
        rw = rw.max(1.0);
        rh = rh.max(1.0);
    }
    let bin_h = rh / p.out_h as f32;
    let bin_w = rw / p.out_w as f32;
    let (gh, gw) = if p.sampling_ratio > 0 {
        (p.sampling_ratio as i64, p.sampling_ratio as i64)
    } else {
        (bin_h.ceil() as i64, bin_w.ceil() as i64)
    };
    let count = (gh * gw).max(1) as f32;
    let mut taps = Vec::with_capacity(p.out_h * p.out_w * (gh.max(0) * gw.max(0) * 4) as usize);
    let mut starts = Vec::with_capacity(p.out_h * p.out_w + 1);
    for ph in 0..p.out_h {
        for pw in 0..p.out_w {
            starts.push(taps.len());
            for iy in 0..gh.max(0) {
                let y = sy + ph as f32 * bin_h + (iy as f32 + 0.5) * bin_h / gh as f32;
                for ix in 0..gw.max(0) {
                    let x = sx + pw as f32 * bin_w + (ix as f32 + 0.5) * bin_w / gw as f32;
                    bilinear_taps(y, x, h, w, count, &mut taps);
                }
            }
        }
    }
    starts.push(taps.len());
    RoiTaps { taps, starts }
}

/// torchvision's `bilinear_interpolate` (and `bilinear_interpolate_gradient`): samples more than
/// one cell outside the map read zero; nearer ones are clamped onto the border.
fn bilinear_taps(y: f32, x: f32, h: usize, w: usize, count: f32, out: &mut Vec<Tap>) {
    let (hf, wf) = (h as f32, w as f32);
    if y < -1.0 || y > hf || x < -1.0 || x > wf || h == 0 || w == 0 {
        return;
    }
    let (mut y, mut x) = (y.max(0.0), x.max(0.0));
    let (mut yl, mut xl) = (y as usize, x as usize);
    let (yh, xh);
    if yl >= h - 1 {
        yl = h - 1;
        yh = yl;
        y = yl as f32;
    } else {
        yh = yl + 1;
    }
    if xl >= w - 1 {
        xl = w - 1;
        xh = xl;
        x = xl as f32;
    } else {
        xh = xl + 1;
    }
    let (ly, lx) = (y - yl as f32, x - xl as f32);
    let (hy, hx) = (1.0 - ly, 1.0 - lx);
    for (pixel, weight) in [
        (yl * w + xl, hy * hx),
        (yl * w + xh, hy * lx),
        (yh * w + xl, ly * hx),
        (yh * w + xh, ly * lx),
    ] {
        out.push(Tap {
            pixel,
            weight: weight / count,
        });
    }
}

/// Feature-map shape `[N, H, W, C]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Nhwc {
    pub n: usize,
    pub h: usize,
    pub w: usize,
    pub c: usize,
}

/// Forward pass on plain slices: `features` is `[N, H, W, C]`, the result `[R, PH, PW, C]`.
/// RoIs whose batch index is out of range produce zeros (the op checks them beforehand).
pub fn forward(features: &[f32], dims: Nhwc, rois: &[Roi], p: &RoiAlignParams) -> Vec<f32> {
    let c = dims.c;
    let per_roi = p.out_h * p.out_w * c;
    let mut out = vec![0f32; rois.len() * per_roi];
    if per_roi == 0 {
        return out;
    }
    out.par_chunks_mut(per_roi)
        .zip(rois.par_iter())
        .for_each(|(dst, roi)| {
            if roi.batch >= dims.n {
                return;
            }
            let plane = &features[roi.batch * dims.h * dims.w * c..][..dims.h * dims.w * c];
            let t = roi_taps(roi, dims.h, dims.w, p);
            for (bin, acc) in dst.chunks_exact_mut(c).enumerate() {
                for tap in &t.taps[t.starts[bin]..t.starts[bin + 1]] {
                    let src = &plane[tap.pixel * c..][..c];
                    for (a, &s) in acc.iter_mut().zip(src) {
                        *a += tap.weight * s;
                    }
                }
            }
        });
    out
}

/// Gradient with respect to the features: scatters each output gradient back through the same
/// taps. RoIs are split across threads, each accumulating into its own buffer, then summed, so
/// the result does not depend on scheduling beyond float addition order of the partial sums.
pub fn backward(grad_out: &[f32], dims: Nhwc, rois: &[Roi], p: &RoiAlignParams) -> Vec<f32> {
    let c = dims.c;
    let total = dims.n * dims.h * dims.w * c;
    let per_roi = p.out_h * p.out_w * c;
    if per_roi == 0 || rois.is_empty() {
        return vec![0f32; total];
    }
    let threads = rayon::current_num_threads().max(1);
    let chunk = rois.len().div_ceil(threads);
    let partials: Vec<Vec<f32>> = rois
        .par_chunks(chunk)
        .enumerate()
        .map(|(k, chunk_rois)| {
            let mut g = vec![0f32; total];
            for (j, roi) in chunk_rois.iter().enumerate() {
                if roi.batch >= dims.n {
                    continue;
                }
                let r = k * chunk + j;
                let go = &grad_out[r * per_roi..][..per_roi];
                let plane = &mut g[roi.batch * dims.h * dims.w * c..][..dims.h * dims.w * c];
                let t = roi_taps(roi, dims.h, dims.w, p);
                for (bin, gsrc) in go.chunks_exact(c).enumerate() {
                    for tap in &t.taps[t.starts[bin]..t.starts[bin + 1]] {
                        let dst = &mut plane[tap.pixel * c..][..c];
                        for (d, &s) in dst.iter_mut().zip(gsrc) {
                            *d += tap.weight * s;
                        }
                    }
                }
            }
            g
        })
        .collect();
    let mut it = partials.into_iter();
    let mut sum = it.next().unwrap_or_else(|| vec![0f32; total]);
    for part in it {
        for (s, v) in sum.iter_mut().zip(&part) {
            *s += v;
        }
    }
    sum
}

/// The candle op; RoIs are constants of the op (no gradient flows to boxes, as in torchvision).
struct RoiAlignOp {
    rois: Arc<Vec<Roi>>,
    params: RoiAlignParams,
}

fn dims_of(shape: &Shape) -> candle_core::Result<Nhwc> {
    match shape.dims() {
        &[n, h, w, c] => Ok(Nhwc { n, h, w, c }),
        d => candle_core::bail!("roi_align expects [N, H, W, C] features, got {d:?}"),
    }
}

impl CustomOp1 for RoiAlignOp {
    fn name(&self) -> &'static str {
        "roi-align"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let CpuStorage::F32(data) = s else {
            candle_core::bail!("roi_align supports f32 features only");
        };
        let Some((o0, o1)) = l.contiguous_offsets() else {
            candle_core::bail!("roi_align needs contiguous features");
        };
        let dims = dims_of(l.shape())?;
        let out = forward(&data[o0..o1], dims, &self.rois, &self.params);
        let shape = Shape::from((
            self.rois.len(),
            self.params.out_h,
            self.params.out_w,
            dims.c,
        ));
        Ok((CpuStorage::F32(out), shape))
    }

    fn bwd(
        &self,
        arg: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        let dims = dims_of(arg.shape())?;
        let g = grad_res.flatten_all()?.to_vec1::<f32>()?;
        let gi = backward(&g, dims, &self.rois, &self.params);
        Ok(Some(Tensor::from_vec(gi, arg.shape(), arg.device())?))
    }
}

/// RoIAlign of `features` (`[N, H, W, C]`, f32) → `[R, PH, PW, C]`, differentiable in `features`.
pub fn roi_align(
    features: &Tensor,
    rois: &[Roi],
    params: RoiAlignParams,
) -> candle_core::Result<Tensor> {
    let dims = dims_of(features.shape())?;
    if let Some(bad) = rois.iter().find(|r| r.batch >= dims.n) {
        candle_core::bail!(
            "roi_align: RoI batch index {} but only {} feature maps",
            bad.batch,
            dims.n
        );
    }
    features.contiguous()?.apply_op1(RoiAlignOp {
        rois: Arc::new(rois.to_vec()),
        params,
    })
}
