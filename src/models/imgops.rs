//! Image → tensor conversions and resampling shared by the model families.

use image::RgbImage;
use tract_onnx::prelude::*;

/// Bilinear resize of an RGB image (image's Triangle filter: antialiased when shrinking).
pub fn resize_rgb(img: &RgbImage, w: u32, h: u32) -> RgbImage {
    if img.width() == w && img.height() == h {
        return img.clone();
    }
    image::imageops::resize(img, w, h, image::imageops::FilterType::Triangle)
}

/// NCHW f32 tensor of size `out_w`×`out_h` with `img` at the top-left, `f(channel, value)`
/// applied to each pixel and zeros elsewhere (right/bottom padding).
pub fn nchw_padded(
    img: &RgbImage,
    out_w: usize,
    out_h: usize,
    f: impl Fn(usize, u8) -> f32,
) -> Tensor {
    let plane = out_w * out_h;
    let mut data = vec![0f32; 3 * plane];
    let (w, h) = (img.width() as usize, img.height() as usize);
    for y in 0..h.min(out_h) {
        for x in 0..w.min(out_w) {
            let p = img.get_pixel(x as u32, y as u32).0;
            for c in 0..3 {
                data[c * plane + y * out_w + x] = f(c, p[c]);
            }
        }
    }
    // Shape and length agree by construction.
    Tensor::from_shape(&[1, 3, out_h, out_w], &data).unwrap_or_else(|_| Tensor::default())
}

/// NHWC f32 tensor from an RGB image of exactly the model's size.
pub fn nhwc(img: &RgbImage, f: impl Fn(u8) -> f32) -> Tensor {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let data: Vec<f32> = img.as_raw().iter().map(|&v| f(v)).collect();
    Tensor::from_shape(&[1, h, w, 3], &data).unwrap_or_else(|_| Tensor::default())
}

/// Where an image sits inside a square model input after an aspect-preserving resize with
/// centred zero padding (MediaPipe's `keep_aspect_ratio`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Letterbox {
    /// Model input side in pixels.
    pub side: u32,
    /// Scaled image size and its offset inside the square.
    pub w: u32,
    pub h: u32,
    pub x0: u32,
    pub y0: u32,
    /// Image pixels per model pixel.
    pub scale: f32,
}

impl Letterbox {
    pub fn new(img_w: u32, img_h: u32, side: u32) -> Self {
        let s = side as f32 / img_w.max(img_h).max(1) as f32;
        let w = ((img_w as f32 * s).round() as u32).clamp(1, side);
        let h = ((img_h as f32 * s).round() as u32).clamp(1, side);
        Self {
            side,
            w,
            h,
            x0: (side - w) / 2,
            y0: (side - h) / 2,
            scale: img_w.max(img_h) as f32 / side as f32,
        }
    }

    /// The letterboxed square image.
    pub fn apply(&self, img: &RgbImage) -> RgbImage {
        let small = resize_rgb(img, self.w, self.h);
        let mut out = RgbImage::new(self.side, self.side);
        image::imageops::replace(&mut out, &small, self.x0 as i64, self.y0 as i64);
        out
    }

    /// Model-input pixel → image pixel.
    pub fn to_image(&self, x: f32, y: f32) -> (f32, f32) {
        (
            (x - self.x0 as f32) * self.scale,
            (y - self.y0 as f32) * self.scale,
        )
    }
}

/// Bilinear sample with zeros outside the image; `(x, y)` in pixel coordinates where pixel
/// centres are at `i + 0.5`.
pub fn sample(img: &RgbImage, x: f32, y: f32) -> [f32; 3] {
    let (w, h) = (img.width() as i64, img.height() as i64);
    let fx = x - 0.5;
    let fy = y - 0.5;
    let x0 = fx.floor() as i64;
    let y0 = fy.floor() as i64;
    let ax = fx - x0 as f32;
    let ay = fy - y0 as f32;
    let mut out = [0f32; 3];
    for (dy, wy) in [(0, 1.0 - ay), (1, ay)] {
        for (dx, wx) in [(0, 1.0 - ax), (1, ax)] {
            let (xi, yi) = (x0 + dx, y0 + dy);
            if xi < 0 || yi < 0 || xi >= w || yi >= h {
                continue;
            }
            let p = img.get_pixel(xi as u32, yi as u32).0;
            for c in 0..3 {
                out[c] += wx * wy * p[c] as f32;
            }
        }
    }
    out
}

/// A rotated square region of an image (centre, side and rotation in image pixels/radians).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RotatedRect {
    pub cx: f32,
    pub cy: f32,
    pub size: f32,
    /// Clockwise on screen (y down), as MediaPipe's `NormalizedRect.rotation`.
    pub rotation: f32,
}

impl RotatedRect {
    /// Crop-normalised coordinates (0..1 across the crop) → image pixels.
    pub fn to_image(&self, u: f32, v: f32) -> (f32, f32) {
        let (x, y) = (u - 0.5, v - 0.5);
        let (s, c) = self.rotation.sin_cos();
        (
            self.cx + (c * x - s * y) * self.size,
            self.cy + (s * x + c * y) * self.size,
        )
    }

    /// The crop resampled to `out`×`out` pixels (zeros outside the image).
    pub fn crop(&self, img: &RgbImage, out: u32) -> RgbImage {
        let mut dst = RgbImage::new(out, out);
        for v in 0..out {
            for u in 0..out {
                let (x, y) =
                    self.to_image((u as f32 + 0.5) / out as f32, (v as f32 + 0.5) / out as f32);
                let p = sample(img, x, y);
                dst.put_pixel(
                    u,
                    v,
                    image::Rgb(p.map(|c| c.round().clamp(0.0, 255.0) as u8)),
                );
            }
        }
        dst
    }
}

/// Bilinear resize of a single-channel f32 map, `align_corners = False` (as PyTorch's
/// `F.interpolate`, which SAM uses for its mask logits).
pub fn resize_f32(src: &[f32], sw: usize, sh: usize, dw: usize, dh: usize) -> Vec<f32> {
    let mut dst = vec![0f32; dw * dh];
    let sx = sw as f32 / dw as f32;
    let sy = sh as f32 / dh as f32;
    let taps = |d: usize, s: f32, n: usize| -> (usize, usize, f32) {
        let f = ((d as f32 + 0.5) * s - 0.5).max(0.0);
        let i0 = (f.floor() as usize).min(n - 1);
        let i1 = (i0 + 1).min(n - 1);
        (i0, i1, f - i0 as f32)
    };
    let xs: Vec<_> = (0..dw).map(|x| taps(x, sx, sw)).collect();
    for y in 0..dh {
        let (y0, y1, ay) = taps(y, sy, sh);
        let r0 = &src[y0 * sw..(y0 + 1) * sw];
        let r1 = &src[y1 * sw..(y1 + 1) * sw];
        for (x, &(x0, x1, ax)) in xs.iter().enumerate() {
            let top = r0[x0] + (r0[x1] - r0[x0]) * ax;
            let bot = r1[x0] + (r1[x1] - r1[x0]) * ax;
            dst[y * dw + x] = top + (bot - top) * ay;
        }
    }
    dst
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn letterbox_centres_and_maps_back() {
        let lb = Letterbox::new(960, 540, 192);
        assert_eq!((lb.w, lb.h, lb.x0, lb.y0), (192, 108, 0, 42));
        let (x, y) = lb.to_image(96.0, 42.0 + 54.0);
        assert!(
            (x - 480.0).abs() < 1e-3 && (y - 270.0).abs() < 1e-3,
            "{x} {y}"
        );
    }

    #[test]
    fn rotated_rect_maps_corners() {
        let r = RotatedRect {
            cx: 100.0,
            cy: 50.0,
            size: 20.0,
            rotation: std::f32::consts::FRAC_PI_2,
        };
        // crop's top-left (u=0,v=0) → rotated 90° clockwise around the centre
        let (x, y) = r.to_image(0.0, 0.0);
        assert!(
            (x - 110.0).abs() < 1e-4 && (y - 40.0).abs() < 1e-4,
            "{x} {y}"
        );
        let (x, y) = r.to_image(0.5, 0.5);
        assert!((x - 100.0).abs() < 1e-4 && (y - 50.0).abs() < 1e-4);
    }

    #[test]
    fn crop_without_rotation_is_a_plain_crop() {
        let img = RgbImage::from_fn(40, 30, |x, y| image::Rgb([x as u8 * 5, y as u8 * 7, 9]));
        let r = RotatedRect {
            cx: 20.0,
            cy: 15.0,
            size: 10.0,
            rotation: 0.0,
        };
        let c = r.crop(&img, 10);
        assert_eq!(c.get_pixel(0, 0).0, img.get_pixel(15, 10).0);
        assert_eq!(c.get_pixel(9, 9).0, img.get_pixel(24, 19).0);
    }

    #[test]
    fn resize_f32_matches_pytorch_bilinear() {
        // F.interpolate(torch.tensor([[[[0.,1.],[2.,3.]]]]), size=(4,4), mode="bilinear",
        // align_corners=False)
        let out = resize_f32(&[0.0, 1.0, 2.0, 3.0], 2, 2, 4, 4);
        let want = [
            0.0, 0.25, 0.75, 1.0, 0.5, 0.75, 1.25, 1.5, 1.5, 1.75, 2.25, 2.5, 2.0, 2.25, 2.75, 3.0,
        ];
        for (a, b) in out.iter().zip(want) {
            assert!((a - b).abs() < 1e-6, "{out:?}");
        }
    }

    #[test]
    fn sample_interpolates_and_zero_pads() {
        let img = RgbImage::from_fn(2, 1, |x, _| image::Rgb([x as u8 * 100, 0, 0]));
        assert_eq!(sample(&img, 1.0, 0.5)[0], 50.0);
        assert_eq!(sample(&img, -5.0, 0.5)[0], 0.0);
    }
}
