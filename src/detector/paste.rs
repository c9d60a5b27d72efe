//! Copy-paste augmentation: objects cut out of training frames by their masks and pasted, turned
//! and scaled, onto other training frames (Dwibedi et al., "Cut, Paste and Learn", 2017; Ghiasi
//! et al., "Simple Copy-Paste", 2021). A demonstration shows each object against the few
//! backgrounds it happened to lie on; the pasted copies show it on the others.

use image::RgbImage;
use rand::Rng;

use super::augment::AugmentParams;
use super::data::BoxMask;
use crate::primitives::{BBox, Mask};

/// One object's pixels and mask, cut to its box.
#[derive(Clone, Debug)]
pub struct Cutout {
    pixels: RgbImage,
    /// At the crop's origin (`x0 = y0 = 0`).
    mask: BoxMask,
    pub label: usize,
}

/// Cutouts smaller than this many mask pixels are not worth pasting.
const MIN_CUTOUT_AREA: u64 = 64;

impl Cutout {
    /// The object under `mask` in `img`. `None` for tiny objects and for objects cut by the
    /// frame's edge (pasted whole elsewhere they would show a straight cut).
    pub fn new(img: &RgbImage, mask: &BoxMask, label: usize) -> Option<Self> {
        let (w, h) = (mask.mask.width(), mask.mask.height());
        let touches_edge = mask.x0 == 0
            || mask.y0 == 0
            || mask.x0 + w >= img.width()
            || mask.y0 + h >= img.height();
        if touches_edge || mask.mask.area() < MIN_CUTOUT_AREA {
            return None;
        }
        let pixels = RgbImage::from_fn(w, h, |x, y| *img.get_pixel(mask.x0 + x, mask.y0 + y));
        Some(Self {
            pixels,
            mask: BoxMask {
                x0: 0,
                y0: 0,
                mask: mask.mask.clone(),
            },
            label,
        })
    }

    /// Bilinear coverage at continuous crop coordinates (0 outside).
    fn alpha(&self, u: f32, v: f32) -> f32 {
        let (x0, y0) = ((u - 0.5).floor(), (v - 0.5).floor());
        let (fx, fy) = (u - 0.5 - x0, v - 0.5 - y0);
        let bit = |x: f32, y: f32| -> f32 {
            if self.mask.get(x as i64, y as i64) {
                1.0
            } else {
                0.0
            }
        };
        (1.0 - fy) * ((1.0 - fx) * bit(x0, y0) + fx * bit(x0 + 1.0, y0))
            + fy * ((1.0 - fx) * bit(x0, y0 + 1.0) + fx * bit(x0 + 1.0, y0 + 1.0))
    }

    /// Bilinear colour at continuous crop coordinates, clamped to the crop.
    fn color(&self, u: f32, v: f32) -> [f32; 3] {
        let (w, h) = (self.pixels.width() as f32, self.pixels.height() as f32);
        let (u, v) = ((u - 0.5).clamp(0.0, w - 1.0), (v - 0.5).clamp(0.0, h - 1.0));
        let (x0, y0) = (u.floor(), v.floor());
        let (fx, fy) = (u - x0, v - y0);
        let (x1, y1) = ((x0 + 1.0).min(w - 1.0), (y0 + 1.0).min(h - 1.0));
        let px = |x: f32, y: f32| self.pixels.get_pixel(x as u32, y as u32).0;
        let (a, b, c, d) = (px(x0, y0), px(x1, y0), px(x0, y1), px(x1, y1));
        std::array::from_fn(|k| {
            (1.0 - fy) * ((1.0 - fx) * a[k] as f32 + fx * b[k] as f32)
                + fy * ((1.0 - fx) * c[k] as f32 + fx * d[k] as f32)
        })
    }
}

/// One pasted object: its box, class and mask in the output frame.
#[derive(Clone, Debug)]
pub struct Pasted {
    pub bbox: BBox,
    pub label: usize,
    pub mask: BoxMask,
}

/// A pasted copy may cover at most this fraction of any box already in the frame.
const MAX_COVER: f32 = 0.05;
const TRIES: usize = 20;

/// Paste between 1 and `p.paste_max` cutouts from `pool` onto `img`, each at any angle and a
/// scale in `p.paste_scale`, where it covers (almost) none of `boxes` or of the earlier pastes.
/// Edges are blended by the mask's bilinear coverage; the new mask is coverage ≥ ½.
pub fn paste(
    img: &mut RgbImage,
    boxes: &[BBox],
    pool: &[Cutout],
    p: &AugmentParams,
    rng: &mut impl Rng,
) -> Vec<Pasted> {
    let mut out = Vec::new();
    if pool.is_empty() || p.paste_max == 0 {
        return out;
    }
    let (iw, ih) = (img.width() as f32, img.height() as f32);
    let mut taken: Vec<BBox> = boxes.to_vec();
    let n = rng.random_range(1..=p.paste_max);
    for _ in 0..n {
        let c = &pool[rng.random_range(0..pool.len())];
        let angle = rng.random_range(0.0..std::f32::consts::TAU);
        let (lo, hi) = (
            p.paste_scale.0.min(p.paste_scale.1),
            p.paste_scale.1.max(p.paste_scale.0),
        );
        let scale = if hi > lo {
            rng.random_range(lo..=hi)
        } else {
            lo
        };
        let (sin, cos) = angle.sin_cos();
        let (cw, ch) = (c.pixels.width() as f32, c.pixels.height() as f32);
        let ex = 0.5 * scale * (cos.abs() * cw + sin.abs() * ch);
        let ey = 0.5 * scale * (sin.abs() * cw + cos.abs() * ch);
        if 2.0 * ex + 2.0 >= iw || 2.0 * ey + 2.0 >= ih {
            continue;
        }
        let spot = (0..TRIES).find_map(|_| {
            let cx = rng.random_range(ex + 1.0..iw - ex - 1.0);
            let cy = rng.random_range(ey + 1.0..ih - ey - 1.0);
            let rect = BBox::new(cx - ex, cy - ey, cx + ex, cy + ey);
            let free = taken
                .iter()
                .all(|b| rect.intersection(b) <= MAX_COVER * b.area().max(1.0));
            free.then_some((cx, cy, rect))
        });
        let Some((cx, cy, rect)) = spot else {
            continue;
        };
        let (x0, y0) = (rect.x0.floor() as u32, rect.y0.floor() as u32);
        let (x1, y1) = (
            (rect.x1.ceil() as u32).min(img.width()),
            (rect.y1.ceil() as u32).min(img.height()),
        );
        let mut mask = Mask::new(x1 - x0, y1 - y0);
        for y in y0..y1 {
            for x in x0..x1 {
                // Output pixel centre → crop coordinates: undo the turn and the scale.
                let (dx, dy) = (x as f32 + 0.5 - cx, y as f32 + 0.5 - cy);
                let u = (cos * dx + sin * dy) / scale + 0.5 * cw;
                let v = (-sin * dx + cos * dy) / scale + 0.5 * ch;
                let a = c.alpha(u, v);
                if a <= 0.0 {
                    continue;
                }
                let src = c.color(u, v);
                for (d, s) in img.get_pixel_mut(x, y).0.iter_mut().zip(src) {
                    *d = (a * s + (1.0 - a) * *d as f32).round().clamp(0.0, 255.0) as u8;
                }
                if a >= 0.5 {
                    mask.set(x - x0, y - y0, true);
                }
            }
        }
        let Some(local) = mask.bbox() else {
            continue;
        };
        let bbox = local.translate(x0 as f32, y0 as f32);
        taken.push(bbox);
        out.push(Pasted {
            bbox,
            label: c.label,
            mask: BoxMask { x0, y0, mask },
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Rgb;
    use rand::SeedableRng;

    fn fill(img: &mut RgbImage, b: &BBox, c: Rgb<u8>) {
        for y in b.y0 as u32..b.y1 as u32 {
            for x in b.x0 as u32..b.x1 as u32 {
                img.put_pixel(x, y, c);
            }
        }
    }

    #[test]
    fn pasted_objects_are_where_their_boxes_say() {
        // A red square on grey, cut out and pasted onto a blank grey frame beside a blue box:
        // each pasted box must be mostly red, and none may cover the blue box.
        let mut src = RgbImage::from_pixel(160, 120, Rgb([128, 128, 128]));
        let obj = BBox::new(40.0, 30.0, 70.0, 60.0);
        fill(&mut src, &obj, Rgb([250, 0, 0]));
        let full = Mask::from_box(160, 120, &obj);
        let cut = Cutout::new(&src, &BoxMask::crop(&full, &obj).unwrap(), 2).unwrap();
        let p = AugmentParams {
            paste_max: 3,
            ..AugmentParams::default()
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let occupied = BBox::new(100.0, 10.0, 140.0, 50.0);
        let mut pasted_any = 0;
        for _ in 0..20 {
            let mut dst = RgbImage::from_pixel(160, 120, Rgb([128, 128, 128]));
            fill(&mut dst, &occupied, Rgb([0, 0, 250]));
            let pasted = paste(
                &mut dst,
                &[occupied],
                std::slice::from_ref(&cut),
                &p,
                &mut rng,
            );
            pasted_any += pasted.len();
            for q in &pasted {
                assert_eq!(q.label, 2);
                assert!(q.bbox.intersection(&occupied) <= MAX_COVER * occupied.area());
                let (mut red, mut n) = (0, 0);
                for y in q.bbox.y0 as u32..q.bbox.y1 as u32 {
                    for x in q.bbox.x0 as u32..q.bbox.x1 as u32 {
                        n += 1;
                        red += (dst.get_pixel(x, y).0[0] > 180) as usize;
                        let r = dst.get_pixel(x, y).0[0];
                        if q.mask.get(x as i64, y as i64) {
                            assert!(r >= 185, "masked pixel ({x}, {y}) is not red: {r}");
                        }
                    }
                }
                // A turned square fills at least half of its enclosing box.
                assert!(red * 2 >= n, "{red}/{n} red in {:?}", q.bbox);
                let area = q.mask.mask.area() as f32;
                let expect = 900.0 * (p.paste_scale.0 * p.paste_scale.0);
                assert!(area >= 0.9 * expect, "pasted area {area}");
            }
        }
        assert!(pasted_any >= 20, "only {pasted_any} pastes in 20 frames");
    }

    #[test]
    fn cutouts_skip_the_frame_edge_and_specks() {
        let img = RgbImage::new(50, 40);
        let edge = BBox::new(0.0, 5.0, 20.0, 25.0);
        let full = Mask::from_box(50, 40, &edge);
        assert!(Cutout::new(&img, &BoxMask::crop(&full, &edge).unwrap(), 0).is_none());
        let speck = BBox::new(10.0, 10.0, 15.0, 15.0);
        let full = Mask::from_box(50, 40, &speck);
        assert!(Cutout::new(&img, &BoxMask::crop(&full, &speck).unwrap(), 0).is_none());
    }
}
