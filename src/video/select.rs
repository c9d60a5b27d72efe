//! Which frames a source yields, and at what size.

use std::ops::Range;

use fast_image_resize as fr;
use image::RgbImage;

use super::demux::Rotation;

/// How to resize frames on the fly. Aspect-preserving resizing never enlarges.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum Resize {
    /// Scale so that the longer side is at most this many pixels (the other side rounded to the
    /// nearest pixel); frames already that small are left alone.
    MaxSide(u32),
    /// Exactly this size, aspect ratio not kept.
    Exact { width: u32, height: u32 },
}

impl Resize {
    /// Output size for a `w × h` frame (after rotation).
    pub fn apply(self, w: u32, h: u32) -> (u32, u32) {
        match self {
            Resize::Exact { width, height } => (width, height),
            Resize::MaxSide(m) => {
                let long = w.max(h);
                if long <= m || m == 0 {
                    return (w, h);
                }
                let scale = |x: u32| {
                    ((u64::from(x) * u64::from(m) * 2 + u64::from(long)) / (2 * u64::from(long)))
                        .max(1) as u32
                };
                (scale(w), scale(h))
            }
        }
    }
}

/// Source frames that a source yields, in display order, from its per-frame timestamps.
///
/// `range` (source frame indices, half-open) is applied first. Then, with a target `fps`, time
/// is cut into slots of `1/fps` seconds starting at the first frame of the range, and the first
/// frame whose timestamp falls in each slot is kept; slots with no frame are skipped, never
/// filled twice. A frame on a slot boundary (within 1/1000 of a slot) counts as inside the
/// later slot, so 30000/1001 fps sampled at 10 fps keeps frames 0, 3, 6, … exactly. A target at or
/// above the source rate keeps every frame.
pub fn select_frames(
    timestamps: &[f64],
    range: Option<Range<usize>>,
    fps: Option<f64>,
) -> Result<Vec<usize>, String> {
    let n = timestamps.len();
    let range = range.unwrap_or(0..n);
    if range.start >= range.end || range.end > n {
        return Err(format!(
            "frame range {}..{} is empty or outside the {n} frames of the source",
            range.start, range.end
        ));
    }
    let Some(fps) = fps else {
        return Ok(range.collect());
    };
    if !(fps.is_finite() && fps > 0.0) {
        return Err(format!("target fps must be a positive number, got {fps}"));
    }
    let t0 = timestamps[range.start];
    let mut out = Vec::new();
    let mut last_slot: Option<i64> = None;
    for i in range {
        let slot = ((timestamps[i] - t0) * fps + 1e-3).floor() as i64;
        if last_slot.is_none_or(|l| slot > l) {
            out.push(i);
            last_slot = Some(slot);
        }
    }
    Ok(out)
}

/// Rotation and resizing applied to every yielded frame.
pub struct Shaper {
    rotation: Option<Rotation>,
    size: Option<(u32, u32)>,
    resizer: fr::Resizer,
    options: fr::ResizeOptions,
}

impl Shaper {
    /// `rotation` is applied when `Some`; `resize` to the rotated `width × height`.
    pub fn new(
        width: u32,
        height: u32,
        rotation: Option<Rotation>,
        resize: Option<Resize>,
    ) -> Self {
        let (w, h) = match rotation {
            Some(r) if r.swaps_axes() => (height, width),
            _ => (width, height),
        };
        let size = resize.map(|r| r.apply(w, h)).filter(|&s| s != (w, h));
        Self {
            rotation: rotation.filter(|&r| r != Rotation::R0),
            size,
            resizer: fr::Resizer::new(),
            // Catmull-Rom (bicubic) with the kernel widened by the scale factor (antialiased,
            // like PIL): of seven filters it reproduces the reference decoder's 960×540 frames
            // best (`scaling_filter_survey` test); bicubic is also ffmpeg's default.
            options: fr::ResizeOptions::new()
                .resize_alg(fr::ResizeAlg::Convolution(fr::FilterType::CatmullRom)),
        }
    }

    /// Size of the frames this shaper produces from `width × height` input.
    pub fn output_size(
        width: u32,
        height: u32,
        rotation: Option<Rotation>,
        resize: Option<Resize>,
    ) -> (u32, u32) {
        let (w, h) = match rotation {
            Some(r) if r.swaps_axes() => (height, width),
            _ => (width, height),
        };
        resize.map_or((w, h), |r| r.apply(w, h))
    }

    pub fn shape(&mut self, img: RgbImage) -> Result<RgbImage, String> {
        let img = match self.rotation {
            Some(Rotation::R90) => image::imageops::rotate90(&img),
            Some(Rotation::R180) => image::imageops::rotate180(&img),
            Some(Rotation::R270) => image::imageops::rotate270(&img),
            _ => img,
        };
        match self.size {
            None => Ok(img),
            Some((w, h)) => resize_rgb(&mut self.resizer, &self.options, &img, w, h),
        }
    }
}

/// Resize an RGB8 image with fast_image_resize (SIMD: SSE4.1/AVX2/NEON).
pub fn resize_rgb(
    resizer: &mut fr::Resizer,
    options: &fr::ResizeOptions,
    img: &RgbImage,
    width: u32,
    height: u32,
) -> Result<RgbImage, String> {
    let src =
        fr::images::ImageRef::new(img.width(), img.height(), img.as_raw(), fr::PixelType::U8x3)
            .map_err(|e| format!("resize source: {e}"))?;
    let mut dst = fr::images::Image::new(width, height, fr::PixelType::U8x3);
    resizer.resize(&src, &mut dst, options).map_err(|e| {
        format!(
            "resizing {}x{} to {width}x{height}: {e}",
            img.width(),
            img.height()
        )
    })?;
    RgbImage::from_raw(width, height, dst.into_vec())
        .ok_or_else(|| format!("resize produced a buffer that is not {width}x{height}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ntsc(n: usize) -> Vec<f64> {
        (0..n).map(|i| i as f64 * 1001.0 / 30000.0).collect()
    }

    #[test]
    fn selection_slots_by_timestamp() {
        let ts = ntsc(287);
        let sel = select_frames(&ts, None, Some(10.0)).unwrap();
        // Integer form of the rule: frame i opens slot floor(i·1001·10/30000).
        let expect: Vec<usize> = (0..287usize)
            .filter(|&i| i == 0 || (i * 10010) / 30000 > ((i - 1) * 10010) / 30000)
            .collect();
        assert_eq!(sel, expect);
        assert_eq!(&sel[..6], &[0, 3, 6, 9, 12, 15]);
        assert_eq!(sel.len(), 96);
        assert_eq!(select_frames(&ts, None, Some(60.0)).unwrap().len(), 287);
        assert_eq!(select_frames(&ts, None, None).unwrap().len(), 287);
        let sel = select_frames(&ts, Some(100..110), Some(15.0)).unwrap();
        assert_eq!(sel, vec![100, 102, 104, 106, 108]);
    }

    #[test]
    fn selection_rejects_bad_requests() {
        let ts = ntsc(10);
        assert!(
            select_frames(&ts, Some(5..5), None)
                .unwrap_err()
                .contains("5..5")
        );
        assert!(
            select_frames(&ts, Some(8..11), None)
                .unwrap_err()
                .contains("10 frames")
        );
        assert!(
            select_frames(&ts, None, Some(0.0))
                .unwrap_err()
                .contains("positive")
        );
        assert!(select_frames(&ts, None, Some(f64::NAN)).is_err());
    }

    #[test]
    fn max_side_keeps_aspect_and_never_enlarges() {
        assert_eq!(Resize::MaxSide(960).apply(1280, 720), (960, 540));
        assert_eq!(Resize::MaxSide(640).apply(720, 1280), (360, 640));
        assert_eq!(Resize::MaxSide(2000).apply(1280, 720), (1280, 720));
        assert_eq!(Resize::MaxSide(100).apply(1000, 3), (100, 1));
        assert_eq!(Resize::MaxSide(333).apply(1280, 720), (333, 187));
        let exact = Resize::Exact {
            width: 300,
            height: 300,
        };
        assert_eq!(exact.apply(1280, 720), (300, 300));
        assert_eq!(
            Shaper::output_size(1280, 720, Some(Rotation::R90), Some(Resize::MaxSide(640))),
            (360, 640)
        );
    }

    #[test]
    fn shaper_rotates_then_resizes() {
        let mut img = RgbImage::new(4, 2);
        img.put_pixel(0, 0, image::Rgb([255, 0, 0]));
        let mut s = Shaper::new(4, 2, Some(Rotation::R90), None);
        let out = s.shape(img.clone()).unwrap();
        assert_eq!(out.dimensions(), (2, 4));
        // Clockwise: the top-left pixel moves to the top-right.
        assert_eq!(out.get_pixel(1, 0).0, [255, 0, 0]);
        let mut s = Shaper::new(
            4,
            2,
            None,
            Some(Resize::Exact {
                width: 2,
                height: 1,
            }),
        );
        let out = s.shape(img).unwrap();
        assert_eq!(out.dimensions(), (2, 1));
        // The left output pixel averages the red corner with black neighbours.
        let p = out.get_pixel(0, 0).0;
        assert!(p[0] > 20 && p[0] < 200 && p[1] == 0, "{p:?}");
    }
}
