//! The paper's training augmentations, applied to an image and its boxes.
//!
//! All geometric steps (flip, resized crop, zoom-out, perspective, affine) are composed into one
//! homography and the image is resampled once, which is faster and blurs less than warping step
//! by step; boxes follow by mapping their corners and taking the enclosing box, as torchvision's
//! v2 transforms do. Output size always equals input size so a batch keeps one feature grid.

use image::{Rgb, RgbImage};
use rand::Rng;
use serde::{Deserialize, Serialize};

use super::data::BoxMask;
use super::paste::{Cutout, paste};
use crate::primitives::BBox;

/// Ranges from DESIGN.md (the paper's list).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AugmentParams {
    pub hflip_p: f32,
    /// Colour-jitter strengths: factors drawn in `[1 − s, 1 + s]`, hue shift in `[−s, s]` turns.
    pub brightness: f32,
    pub contrast: f32,
    pub saturation: f32,
    pub hue: f32,
    /// Random resized crop: area fraction and aspect-ratio ranges, then resized back.
    pub crop_scale: (f32, f32),
    pub crop_ratio: (f32, f32),
    /// Zoom-out: the frame's side grows by a factor in this range (the image shrinks inside it,
    /// on a grey canvas), with probability `zoom_out_p`. "Zoom-out 20–100 %" read as +20 to +100 %.
    pub zoom_out: (f32, f32),
    pub zoom_out_p: f32,
    /// Perspective: corners move inwards by up to this fraction of the half-size, with
    /// probability `perspective_p` (torchvision `RandomPerspective`).
    pub perspective: f32,
    pub perspective_p: f32,
    /// Affine: rotation (degrees), translation (fraction of size), scale range, x-shear (degrees).
    pub rotation_deg: f32,
    pub translate: f32,
    pub scale: (f32, f32),
    pub shear_deg: f32,
    /// Boxes keeping less than this fraction of their transformed area inside the image drop.
    pub min_visible: f32,
    /// Copy-paste (not in the paper; Dwibedi et al., "Cut, Paste and Learn", 2017): with this
    /// probability a copy gets 1 to `paste_max` extra objects cut out by their masks from other
    /// training frames, turned to any angle, scaled by `paste_scale` and pasted where they cover
    /// no other box. One demonstration shows each object against few backgrounds (an object
    /// that rests on a dark tray is learnt with the tray); pasted copies show it on others.
    #[serde(default)]
    pub paste_p: f32,
    #[serde(default)]
    pub paste_max: usize,
    #[serde(default = "unit_range")]
    pub paste_scale: (f32, f32),
}

fn unit_range() -> (f32, f32) {
    (1.0, 1.0)
}

impl AugmentParams {
    /// Rejects settings that would draw from empty or inverted ranges.
    pub fn validate(&self) -> anyhow::Result<()> {
        crate::util::ensure_fractions(
            "augment",
            &[
                ("hflip_p", self.hflip_p),
                ("zoom_out_p", self.zoom_out_p),
                ("perspective_p", self.perspective_p),
                ("paste_p", self.paste_p),
            ],
        )?;
        anyhow::ensure!(
            (0.0..=180.0).contains(&self.rotation_deg),
            "augment rotation_deg must be in [0, 180], got {}",
            self.rotation_deg
        );
        anyhow::ensure!(
            (0.0..=0.5).contains(&self.hue),
            "augment hue must be in [0, 0.5] turns, got {}",
            self.hue
        );
        let (a, b) = self.paste_scale;
        anyhow::ensure!(
            a > 0.0 && a <= b && b.is_finite(),
            "augment paste_scale must be 0 < min ≤ max, got ({a}, {b})"
        );
        Ok(())
    }
}

impl Default for AugmentParams {
    fn default() -> Self {
        Self {
            hflip_p: 0.5,
            brightness: 0.1,
            contrast: 0.1,
            saturation: 0.1,
            // The paper's 0.1 turns green parts yellow and teal ones blue: for a detector of
            // particular objects among look-alikes, hue is identity. Issue 6's report: hue 0
            // beat 0.1 on all 3 seeds, on 2 test sets (mean mAP@.5 0.639 → 0.701 and 0.520 → 0.584).
            hue: 0.0,
            crop_scale: (0.8, 1.0),
            crop_ratio: (0.9, 1.1),
            zoom_out: (1.2, 2.0),
            zoom_out_p: 0.5,
            perspective: 0.2,
            perspective_p: 0.5,
            // The paper's ±15° suits a fixed camera; a robot sees objects on a table at any
            // yaw, and with ±15° the detector misses most turned objects (issue 6's report:
            // test-scene mAP@.5 0.45 → 0.77 with any angle and mask-tight boxes).
            rotation_deg: 180.0,
            translate: 0.1,
            scale: (0.9, 1.1),
            shear_deg: 5.0,
            min_visible: 0.25,
            paste_p: 0.5,
            paste_max: 3,
            paste_scale: (0.8, 1.25),
        }
    }
}

/// A 3×3 projective map on continuous pixel coordinates (row-major).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Homography(pub [[f64; 3]; 3]);

impl Homography {
    pub const IDENTITY: Homography =
        Homography([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);

    fn affine(a: f64, b: f64, c: f64, d: f64, e: f64, f: f64) -> Self {
        Homography([[a, b, c], [d, e, f], [0.0, 0.0, 1.0]])
    }

    /// `self` after `first`.
    pub fn then_after(&self, first: &Homography) -> Homography {
        let (a, b) = (&self.0, &first.0);
        let mut m = [[0.0; 3]; 3];
        for (i, row) in m.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = (0..3).map(|k| a[i][k] * b[k][j]).sum();
            }
        }
        Homography(m)
    }

    pub fn apply(&self, x: f64, y: f64) -> (f64, f64) {
        let m = &self.0;
        let w = m[2][0] * x + m[2][1] * y + m[2][2];
        (
            (m[0][0] * x + m[0][1] * y + m[0][2]) / w,
            (m[1][0] * x + m[1][1] * y + m[1][2]) / w,
        )
    }

    pub fn inverse(&self) -> Option<Homography> {
        let m = &self.0;
        let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
        if det.abs() < 1e-12 || !det.is_finite() {
            return None;
        }
        let inv = |a: f64| a / det;
        Some(Homography([
            [
                inv(m[1][1] * m[2][2] - m[1][2] * m[2][1]),
                inv(m[0][2] * m[2][1] - m[0][1] * m[2][2]),
                inv(m[0][1] * m[1][2] - m[0][2] * m[1][1]),
            ],
            [
                inv(m[1][2] * m[2][0] - m[1][0] * m[2][2]),
                inv(m[0][0] * m[2][2] - m[0][2] * m[2][0]),
                inv(m[0][2] * m[1][0] - m[0][0] * m[1][2]),
            ],
            [
                inv(m[1][0] * m[2][1] - m[1][1] * m[2][0]),
                inv(m[0][1] * m[2][0] - m[0][0] * m[2][1]),
                inv(m[0][0] * m[1][1] - m[0][1] * m[1][0]),
            ],
        ]))
    }

    /// The map taking the four `src` points onto `dst` (direct linear solve).
    pub fn from_points(src: [(f64, f64); 4], dst: [(f64, f64); 4]) -> Option<Homography> {
        let mut a = [[0.0f64; 9]; 8];
        for k in 0..4 {
            let ((x, y), (u, v)) = (src[k], dst[k]);
            a[2 * k] = [x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y, u];
            a[2 * k + 1] = [0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y, v];
        }
        // Gauss-Jordan with partial pivoting on the 8×8 system (last column is the right side).
        for col in 0..8 {
            let piv = (col..8).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
            if a[piv][col].abs() < 1e-12 {
                return None;
            }
            a.swap(col, piv);
            let p = a[col][col];
            for v in a[col].iter_mut() {
                *v /= p;
            }
            for r in 0..8 {
                if r != col {
                    let f = a[r][col];
                    if f != 0.0 {
                        let pivot_row = a[col];
                        for (v, p) in a[r].iter_mut().zip(pivot_row) {
                            *v -= f * p;
                        }
                    }
                }
            }
        }
        let h: Vec<f64> = (0..8).map(|r| a[r][8]).collect();
        Some(Homography([
            [h[0], h[1], h[2]],
            [h[3], h[4], h[5]],
            [h[6], h[7], 1.0],
        ]))
    }
}

/// Draws the geometric part: the input→output map for a `w × h` image.
pub fn random_geometry(w: f64, h: f64, p: &AugmentParams, rng: &mut impl Rng) -> Homography {
    let mut m = Homography::IDENTITY;
    if rng.random::<f32>() < p.hflip_p {
        m = Homography::affine(-1.0, 0.0, w, 0.0, 1.0, 0.0).then_after(&m);
    }
    // Random resized crop (torchvision's sampling, up to 10 tries, else the whole image).
    for _ in 0..10 {
        let area = w * h * rng.random_range(p.crop_scale.0..=p.crop_scale.1) as f64;
        let (lr0, lr1) = ((p.crop_ratio.0 as f64).ln(), (p.crop_ratio.1 as f64).ln());
        let ratio = rng.random_range(lr0..=lr1).exp();
        let cw = (area * ratio).sqrt().round();
        let ch = (area / ratio).sqrt().round();
        if cw > 0.0 && ch > 0.0 && cw <= w && ch <= h {
            let x0 = rng.random_range(0.0..=(w - cw));
            let y0 = rng.random_range(0.0..=(h - ch));
            let sx = w / cw;
            let sy = h / ch;
            m = Homography::affine(sx, 0.0, -x0 * sx, 0.0, sy, -y0 * sy).then_after(&m);
            break;
        }
    }
    if rng.random::<f32>() < p.zoom_out_p {
        let f = rng.random_range(p.zoom_out.0..=p.zoom_out.1) as f64;
        let left = rng.random_range(0.0..=(w * (f - 1.0)));
        let top = rng.random_range(0.0..=(h * (f - 1.0)));
        m = Homography::affine(1.0 / f, 0.0, left / f, 0.0, 1.0 / f, top / f).then_after(&m);
    }
    if rng.random::<f32>() < p.perspective_p {
        let d = p.perspective as f64;
        let (hw, hh) = (w / 2.0, h / 2.0);
        let mut jit = |half: f64| rng.random_range(0.0..=(d * half));
        let dst = [
            (jit(hw), jit(hh)),
            (w - jit(hw), jit(hh)),
            (w - jit(hw), h - jit(hh)),
            (jit(hw), h - jit(hh)),
        ];
        let src = [(0.0, 0.0), (w, 0.0), (w, h), (0.0, h)];
        if let Some(persp) = Homography::from_points(src, dst) {
            m = persp.then_after(&m);
        }
    }
    let angle = (rng.random_range(-p.rotation_deg..=p.rotation_deg) as f64).to_radians();
    let tx = rng.random_range(-p.translate..=p.translate) as f64 * w;
    let ty = rng.random_range(-p.translate..=p.translate) as f64 * h;
    let s = rng.random_range(p.scale.0..=p.scale.1) as f64;
    let shear = (rng.random_range(-p.shear_deg..=p.shear_deg) as f64).to_radians();
    let (cx, cy) = (w / 2.0, h / 2.0);
    let (sin, cos) = angle.sin_cos();
    // Rotation · x-shear · scale about the centre, then translation.
    let (a, b) = (cos * s, (cos * shear.tan() - sin) * s);
    let (c, d) = (sin * s, (sin * shear.tan() + cos) * s);
    let aff = Homography::affine(
        a,
        b,
        cx + tx - a * cx - b * cy,
        c,
        d,
        cy + ty - c * cx - d * cy,
    );
    aff.then_after(&m)
}

/// Colour jitter in random order (torchvision `ColorJitter`), in place.
pub fn color_jitter(img: &mut RgbImage, p: &AugmentParams, rng: &mut impl Rng) {
    let mut f = |s: f32| rng.random_range((1.0 - s).max(0.0)..=1.0 + s);
    let b = f(p.brightness);
    let c = f(p.contrast);
    let s = f(p.saturation);
    let h = rng.random_range(-p.hue..=p.hue);
    let mut order = [0u8, 1, 2, 3];
    for i in (1..4).rev() {
        order.swap(i, rng.random_range(0..=i));
    }
    let mut px: Vec<[f32; 3]> = img
        .pixels()
        .map(|p| [p.0[0] as f32, p.0[1] as f32, p.0[2] as f32])
        .collect();
    let gray = |q: &[f32; 3]| 0.299 * q[0] + 0.587 * q[1] + 0.114 * q[2];
    for op in order {
        match op {
            0 => px
                .iter_mut()
                .flatten()
                .for_each(|v| *v = (*v * b).clamp(0.0, 255.0)),
            1 => {
                let mean = px.iter().map(gray).sum::<f32>() / px.len().max(1) as f32;
                px.iter_mut()
                    .flatten()
                    .for_each(|v| *v = ((*v - mean) * c + mean).clamp(0.0, 255.0));
            }
            2 => px.iter_mut().for_each(|q| {
                let g = gray(q);
                q.iter_mut()
                    .for_each(|v| *v = ((*v - g) * s + g).clamp(0.0, 255.0));
            }),
            _ if h != 0.0 => px.iter_mut().for_each(|q| *q = shift_hue(*q, h)),
            _ => {}
        }
    }
    for (dst, q) in img.pixels_mut().zip(px) {
        *dst = Rgb([q[0].round() as u8, q[1].round() as u8, q[2].round() as u8]);
    }
}

/// Rotate the hue of an RGB (0..255) colour by `turns` of the colour wheel via HSV.
fn shift_hue(q: [f32; 3], turns: f32) -> [f32; 3] {
    let [r, g, b] = q;
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let delta = max - min;
    if delta <= 0.0 {
        return q;
    }
    let mut hue = if max == r {
        ((g - b) / delta).rem_euclid(6.0)
    } else if max == g {
        (b - r) / delta + 2.0
    } else {
        (r - g) / delta + 4.0
    } / 6.0;
    hue = (hue + turns).rem_euclid(1.0);
    let (v, s) = (max, delta / max);
    let h6 = hue * 6.0;
    let i = h6.floor();
    let f = h6 - i;
    let (p, qq, t) = (v * (1.0 - s), v * (1.0 - s * f), v * (1.0 - s * (1.0 - f)));
    match i as i32 % 6 {
        0 => [v, t, p],
        1 => [qq, v, p],
        2 => [p, v, t],
        3 => [p, qq, v],
        4 => [t, p, v],
        _ => [v, p, qq],
    }
}

/// Resample `img` through the input→output map `m` (bilinear, grey outside), same size.
pub fn warp(img: &RgbImage, m: &Homography) -> RgbImage {
    let (w, h) = (img.width(), img.height());
    let Some(inv) = m.inverse() else {
        return img.clone();
    };
    let mut out = RgbImage::from_pixel(w, h, Rgb([127, 127, 127]));
    let src = img.as_raw();
    let (wi, hi) = (w as i64, h as i64);
    for y in 0..h {
        for x in 0..w {
            let (u, v) = inv.apply(x as f64 + 0.5, y as f64 + 0.5);
            let (u, v) = (u - 0.5, v - 0.5);
            if !(u > -1.0 && v > -1.0 && u < w as f64 && v < h as f64) {
                continue;
            }
            let (x0, y0) = (u.floor() as i64, v.floor() as i64);
            let (fx, fy) = ((u - x0 as f64) as f32, (v - y0 as f64) as f32);
            let mut acc = [0f32; 3];
            for (dy, wy) in [(0, 1.0 - fy), (1, fy)] {
                for (dx, wx) in [(0, 1.0 - fx), (1, fx)] {
                    let (sx, sy) = (x0 + dx, y0 + dy);
                    let wgt = wx * wy;
                    let pix = if sx >= 0 && sy >= 0 && sx < wi && sy < hi {
                        let o = 3 * (sy as usize * w as usize + sx as usize);
                        [src[o] as f32, src[o + 1] as f32, src[o + 2] as f32]
                    } else {
                        [127.0; 3]
                    };
                    for c in 0..3 {
                        acc[c] += wgt * pix[c];
                    }
                }
            }
            out.put_pixel(
                x,
                y,
                Rgb([
                    acc[0].round().clamp(0.0, 255.0) as u8,
                    acc[1].round().clamp(0.0, 255.0) as u8,
                    acc[2].round().clamp(0.0, 255.0) as u8,
                ]),
            );
        }
    }
    out
}

/// Map boxes through `m`: enclosing box of the mapped corners, clipped; boxes with too little
/// left inside the image are dropped with their labels. Where an object's mask is known, its box
/// is the tight box of the warped mask instead: the enclosing box of a rotated box is loose (at
/// 45° a square's box grows by √2 a side, IoU 0.5 with the truth), and a detector trained on
/// loose boxes learns to draw them. Ultralytics' `random_perspective` does the same with segments.
pub fn warp_boxes(
    boxes: &[BBox],
    labels: &[usize],
    masks: &[Option<&BoxMask>],
    m: &Homography,
    w: f32,
    h: f32,
    min_visible: f32,
) -> (Vec<BBox>, Vec<usize>) {
    let inv = m.inverse();
    let mut ob = Vec::new();
    let mut ol = Vec::new();
    for (k, (b, &l)) in boxes.iter().zip(labels).enumerate() {
        let corners = [(b.x0, b.y0), (b.x1, b.y0), (b.x1, b.y1), (b.x0, b.y1)]
            .map(|(x, y)| m.apply(x as f64, y as f64));
        let xs = corners.map(|c| c.0 as f32);
        let ys = corners.map(|c| c.1 as f32);
        let full = BBox::new(
            xs.iter().copied().fold(f32::INFINITY, f32::min),
            ys.iter().copied().fold(f32::INFINITY, f32::min),
            xs.iter().copied().fold(f32::NEG_INFINITY, f32::max),
            ys.iter().copied().fold(f32::NEG_INFINITY, f32::max),
        );
        if !full.is_finite() || full.is_empty() {
            continue;
        }
        let clipped = full.clamp(w, h);
        if clipped.width() < 2.0
            || clipped.height() < 2.0
            || clipped.area() < min_visible * full.area()
        {
            continue;
        }
        let tight = match (masks.get(k).copied().flatten(), &inv) {
            (Some(mask), Some(inv)) => match warped_mask_box(mask, &clipped, inv) {
                Some(t) => t,
                // The object's pixels all left the frame (or fell between samples).
                None => continue,
            },
            _ => clipped,
        };
        if tight.width() >= 2.0 && tight.height() >= 2.0 {
            ob.push(tight);
            ol.push(l);
        }
    }
    (ob, ol)
}

/// Tight box of `mask` after the map whose inverse
/// is `inv`, sampled at output pixel centres inside `region` (the source pixel under each centre).
fn warped_mask_box(mask: &BoxMask, region: &BBox, inv: &Homography) -> Option<BBox> {
    let (x0, y0) = (
        region.x0.floor().max(0.0) as u32,
        region.y0.floor().max(0.0) as u32,
    );
    let (x1, y1) = (region.x1.ceil() as u32, region.y1.ceil() as u32);
    let mut tight: Option<(u32, u32, u32, u32)> = None;
    for y in y0..y1 {
        for x in x0..x1 {
            let (u, v) = inv.apply(x as f64 + 0.5, y as f64 + 0.5);
            let (u, v) = (u.floor() as i64, v.floor() as i64);
            if mask.get(u, v) {
                tight = Some(match tight {
                    None => (x, y, x, y),
                    Some((a, b, c, d)) => (a.min(x), b.min(y), c.max(x), d.max(y)),
                });
            }
        }
    }
    tight.map(|(a, b, c, d)| BBox::new(a as f32, b as f32, (c + 1) as f32, (d + 1) as f32))
}

/// One augmented copy of an image and its boxes; `masks[i]`, where given, is box `i`'s object
/// mask and makes its box exact (see [`warp_boxes`]). Objects from `pool` are pasted first
/// (with probability `p.paste_p`), then the whole frame is warped and its colours jittered. A
/// Gaussian blur with a 1-tap kernel (the paper's "kernel 1, sigma 0.01") is the identity, so it
/// is not applied.
pub fn augment(
    img: &RgbImage,
    boxes: &[BBox],
    labels: &[usize],
    masks: &[Option<&BoxMask>],
    pool: &[Cutout],
    p: &AugmentParams,
    rng: &mut impl Rng,
) -> (RgbImage, Vec<BBox>, Vec<usize>) {
    let (w, h) = (img.width() as f64, img.height() as f64);
    let mut boxes = boxes.to_vec();
    let mut labels = labels.to_vec();
    let mut masks = masks.to_vec();
    masks.resize(boxes.len(), None);
    let mut canvas = None;
    let mut pasted = Vec::new();
    if !pool.is_empty() && p.paste_max > 0 && rng.random::<f32>() < p.paste_p {
        let mut c = img.clone();
        pasted = paste(&mut c, &boxes, pool, p, rng);
        canvas = Some(c);
    }
    for q in &pasted {
        boxes.push(q.bbox);
        labels.push(q.label);
        masks.push(Some(&q.mask));
    }
    let src = canvas.as_ref().unwrap_or(img);
    let m = random_geometry(w, h, p, rng);
    let mut out = warp(src, &m);
    color_jitter(&mut out, p, rng);
    let (b, l) = warp_boxes(
        &boxes,
        &labels,
        &masks,
        &m,
        w as f32,
        h as f32,
        p.min_visible,
    );
    (out, b, l)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn homography_from_points_maps_corners() {
        let src = [(0.0, 0.0), (10.0, 0.0), (10.0, 8.0), (0.0, 8.0)];
        let dst = [(1.0, 1.0), (9.0, 0.5), (10.0, 8.0), (0.0, 7.0)];
        let m = Homography::from_points(src, dst).unwrap();
        for (s, d) in src.iter().zip(dst) {
            let (x, y) = m.apply(s.0, s.1);
            assert!((x - d.0).abs() < 1e-9 && (y - d.1).abs() < 1e-9);
        }
        let back = m.inverse().unwrap().then_after(&m);
        let (x, y) = back.apply(3.0, 4.0);
        assert!((x - 3.0).abs() < 1e-9 && (y - 4.0).abs() < 1e-9);
    }

    #[test]
    fn flip_moves_pixels_and_boxes_together() {
        let mut img = RgbImage::from_pixel(40, 20, Rgb([0, 0, 0]));
        for y in 5..10 {
            for x in 2..8 {
                img.put_pixel(x, y, Rgb([255, 255, 255]));
            }
        }
        let m = Homography::affine(-1.0, 0.0, 40.0, 0.0, 1.0, 0.0);
        let out = warp(&img, &m);
        assert_eq!(out.get_pixel(35, 7).0, [255, 255, 255]);
        assert_eq!(out.get_pixel(5, 7).0, [0, 0, 0]);
        let (b, _) = warp_boxes(
            &[BBox::new(2.0, 5.0, 8.0, 10.0)],
            &[0],
            &[],
            &m,
            40.0,
            20.0,
            0.25,
        );
        assert_eq!(b, vec![BBox::new(32.0, 5.0, 38.0, 10.0)]);
    }

    #[test]
    fn augmented_boxes_stay_on_the_object() {
        // A white square on black: after any augmentation, every box — the square's own, and
        // those of pasted copies of it (label 1) — must still be mostly white.
        let mut img = RgbImage::from_pixel(128, 96, Rgb([0, 0, 0]));
        for y in 30..60 {
            for x in 40..80 {
                img.put_pixel(x, y, Rgb([255, 255, 255]));
            }
        }
        let square = BBox::new(40.0, 30.0, 80.0, 60.0);
        let full = crate::primitives::Mask::from_box(128, 96, &square);
        let mask = BoxMask::crop(&full, &square).unwrap();
        let pool = [Cutout::new(&img, &mask, 1).unwrap()];
        let p = AugmentParams {
            paste_p: 1.0,
            paste_scale: (0.4, 0.6),
            ..AugmentParams::default()
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut pasted = 0;
        for with_masks in [false, true] {
            for _ in 0..20 {
                let masks = if with_masks {
                    vec![Some(&mask)]
                } else {
                    vec![]
                };
                let pool: &[Cutout] = if with_masks { &pool } else { &[] };
                let (out, b, l) = augment(&img, &[square], &[0], &masks, pool, &p, &mut rng);
                pasted += l.iter().filter(|&&l| l == 1).count();
                for bb in &b {
                    let mut white = 0;
                    let mut n = 0;
                    for y in bb.y0 as u32..bb.y1 as u32 {
                        for x in bb.x0 as u32..bb.x1 as u32 {
                            n += 1;
                            if out.get_pixel(x, y).0[0] > 128 {
                                white += 1;
                            }
                        }
                    }
                    assert!(white as f32 > 0.4 * n as f32, "{white}/{n} in {bb:?}");
                }
            }
        }
        assert!(
            pasted >= 10,
            "{pasted} pasted boxes survived 20 augmentations"
        );
    }

    #[test]
    fn masks_keep_rotated_boxes_tight() {
        // A disc's box does not grow under rotation; the enclosing box of the rotated corners
        // does (by √2 a side at 45°).
        let full = crate::primitives::Mask::from_fn(200, 200, |x, y| {
            let (dx, dy) = (x as f32 + 0.5 - 100.0, y as f32 + 0.5 - 100.0);
            dx * dx + dy * dy <= 30.0 * 30.0
        });
        let b = full.bbox().unwrap();
        let disc = BoxMask::crop(&full, &b).unwrap();
        assert_eq!(b, BBox::new(70.0, 70.0, 130.0, 130.0));
        let (s, c) = std::f64::consts::FRAC_PI_4.sin_cos();
        let rot = Homography::affine(
            c,
            -s,
            100.0 - c * 100.0 + s * 100.0,
            s,
            c,
            100.0 - s * 100.0 - c * 100.0,
        );
        let (loose, _) = warp_boxes(&[b], &[0], &[], &rot, 200.0, 200.0, 0.25);
        let (tight, l) = warp_boxes(&[b], &[7], &[Some(&disc)], &rot, 200.0, 200.0, 0.25);
        assert_eq!(l, vec![7]);
        assert!(loose[0].iou(&b) < 0.55, "corner box {:?}", loose[0]);
        assert!(tight[0].iou(&b) > 0.95, "mask box {:?}", tight[0]);
        // A mask that leaves the frame drops its box; one partly outside is clipped to its pixels.
        let shift = Homography::affine(1.0, 0.0, 95.0, 0.0, 1.0, 0.0);
        let (cut, _) = warp_boxes(&[b], &[0], &[Some(&disc)], &shift, 200.0, 200.0, 0.25);
        assert_eq!(cut, vec![BBox::new(165.0, 70.0, 200.0, 130.0)]);
    }
}
