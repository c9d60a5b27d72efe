//! Drawing for overlays and contact sheets: boxes, translucent masks, bitmap text.
//!
//! Text uses the public-domain `font8x8` glyphs so that reports need no font file on the robot.

use image::{Rgb, RgbImage, imageops};

use super::{BBox, Mask};

/// A colour per object id, distinct for the first dozen and stable across runs.
pub fn palette(i: usize) -> Rgb<u8> {
    const P: [[u8; 3]; 12] = [
        [230, 25, 75],
        [60, 180, 75],
        [0, 130, 200],
        [245, 130, 48],
        [145, 30, 180],
        [70, 240, 240],
        [240, 50, 230],
        [210, 245, 60],
        [250, 190, 212],
        [0, 128, 128],
        [170, 110, 40],
        [255, 225, 25],
    ];
    Rgb(P[i % P.len()])
}

/// Outline of `b` with the given line thickness, clipped to the image.
pub fn draw_box(img: &mut RgbImage, b: &BBox, color: Rgb<u8>, thickness: u32) {
    let (w, h) = (img.width() as i64, img.height() as i64);
    if w == 0 || h == 0 || !b.is_finite() {
        return;
    }
    let x0 = b.x0.floor() as i64;
    let y0 = b.y0.floor() as i64;
    let x1 = b.x1.ceil() as i64 - 1;
    let y1 = b.y1.ceil() as i64 - 1;
    let t = thickness as i64;
    let mut put = |x: i64, y: i64| {
        if (0..w).contains(&x) && (0..h).contains(&y) {
            img.put_pixel(x as u32, y as u32, color);
        }
    };
    for k in 0..t {
        for x in x0..=x1 {
            put(x, y0 + k);
            put(x, y1 - k);
        }
        for y in y0..=y1 {
            put(x0 + k, y);
            put(x1 - k, y);
        }
    }
}

/// Blend `color` into the pixels of `mask` with opacity `alpha` (0..1).
pub fn overlay_mask(img: &mut RgbImage, mask: &Mask, color: Rgb<u8>, alpha: f32) {
    let w = img.width().min(mask.width());
    let h = img.height().min(mask.height());
    let a = alpha.clamp(0.0, 1.0);
    for y in 0..h {
        for x in 0..w {
            if mask.get(x, y) {
                let p = img.get_pixel_mut(x, y);
                for c in 0..3 {
                    p.0[c] = (p.0[c] as f32 * (1.0 - a) + color.0[c] as f32 * a).round() as u8;
                }
            }
        }
    }
}

/// Text in an 8×8 bitmap font scaled by `scale`, on a filled background so it reads on any image.
pub fn draw_text(
    img: &mut RgbImage,
    x: i32,
    y: i32,
    text: &str,
    fg: Rgb<u8>,
    bg: Rgb<u8>,
    scale: u32,
) {
    use font8x8::UnicodeFonts;
    let s = scale.max(1) as i32;
    let (w, h) = (img.width() as i32, img.height() as i32);
    for (ci, ch) in text.chars().enumerate() {
        let glyph = font8x8::BASIC_FONTS.get(ch).unwrap_or([0u8; 8]);
        let ox = x + ci as i32 * 8 * s;
        for (gy, row) in glyph.iter().enumerate() {
            for gx in 0..8 {
                let on = row >> gx & 1 == 1;
                let col = if on { fg } else { bg };
                for dy in 0..s {
                    for dx in 0..s {
                        let px = ox + gx * s + dx;
                        let py = y + gy as i32 * s + dy;
                        if (0..w).contains(&px) && (0..h).contains(&py) {
                            img.put_pixel(px as u32, py as u32, col);
                        }
                    }
                }
            }
        }
    }
}

/// Box with a label tag above it (inside the image when the box touches the top edge).
pub fn draw_labeled_box(img: &mut RgbImage, b: &BBox, label: &str, color: Rgb<u8>) {
    draw_box(img, b, color, 2);
    let ty = if b.y0 >= 10.0 {
        b.y0 as i32 - 9
    } else {
        b.y0 as i32 + 2
    };
    draw_text(img, b.x0 as i32, ty, label, Rgb([255, 255, 255]), color, 1);
}

/// `n` indices spread evenly over `0..frames`, first and last included: which frames (or items)
/// a contact sheet of `n` tiles shows.
pub fn evenly_spaced(frames: usize, n: usize) -> Vec<usize> {
    if frames == 0 {
        return Vec::new();
    }
    let n = n.min(frames).max(1);
    (0..n)
        .map(|k| {
            if n == 1 {
                0
            } else {
                k * (frames - 1) / (n - 1)
            }
        })
        .collect()
}

/// Tile images into a grid of `cols` columns, each scaled to `thumb_w` wide (aspect kept), with an
/// optional caption per tile.
pub fn contact_sheet(tiles: &[(RgbImage, String)], cols: usize, thumb_w: u32) -> RgbImage {
    let cols = cols.max(1);
    let thumb_h = tiles
        .iter()
        .map(|(im, _)| {
            (im.height() as f64 * thumb_w as f64 / im.width().max(1) as f64).round() as u32
        })
        .max()
        .unwrap_or(1)
        .max(1);
    let rows = tiles.len().div_ceil(cols).max(1);
    let gap = 4;
    let mut sheet = RgbImage::from_pixel(
        cols as u32 * (thumb_w + gap) + gap,
        rows as u32 * (thumb_h + gap) + gap,
        Rgb([32, 32, 32]),
    );
    for (i, (im, caption)) in tiles.iter().enumerate() {
        let th = (im.height() as f64 * thumb_w as f64 / im.width().max(1) as f64).round() as u32;
        let thumb = imageops::resize(im, thumb_w, th.max(1), imageops::FilterType::Triangle);
        let x = gap + (i % cols) as u32 * (thumb_w + gap);
        let y = gap + (i / cols) as u32 * (thumb_h + gap);
        imageops::replace(&mut sheet, &thumb, x as i64, y as i64);
        if !caption.is_empty() {
            draw_text(
                &mut sheet,
                x as i32 + 2,
                y as i32 + 2,
                caption,
                Rgb([255, 255, 255]),
                Rgb([0, 0, 0]),
                1,
            );
        }
    }
    sheet
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_outline_pixels() {
        let mut img = RgbImage::new(20, 20);
        draw_box(
            &mut img,
            &BBox::new(2.0, 3.0, 10.0, 12.0),
            Rgb([255, 0, 0]),
            1,
        );
        assert_eq!(img.get_pixel(2, 3).0, [255, 0, 0]);
        assert_eq!(img.get_pixel(9, 11).0, [255, 0, 0]);
        assert_eq!(img.get_pixel(5, 6).0, [0, 0, 0]);
        // Boxes partly outside the image must not panic.
        draw_box(
            &mut img,
            &BBox::new(-1.0, -1.0, 50.0, 50.0),
            Rgb([0, 255, 0]),
            3,
        );
        assert_eq!(img.get_pixel(0, 10).0, [0, 255, 0]);
    }

    #[test]
    fn mask_blend_and_text() {
        let mut img = RgbImage::from_pixel(16, 16, Rgb([0, 0, 0]));
        let m = Mask::from_box(16, 16, &BBox::new(0.0, 0.0, 4.0, 4.0));
        overlay_mask(&mut img, &m, Rgb([200, 100, 0]), 0.5);
        assert_eq!(img.get_pixel(1, 1).0, [100, 50, 0]);
        assert_eq!(img.get_pixel(8, 8).0, [0, 0, 0]);
        draw_text(&mut img, 0, 8, "A", Rgb([255, 255, 255]), Rgb([0, 0, 0]), 1);
        let lit = (0..8)
            .flat_map(|x| (8..16).map(move |y| (x, y)))
            .filter(|(x, y)| img.get_pixel(*x, *y).0[0] == 255)
            .count();
        assert!(lit > 10, "glyph 'A' should light pixels, lit {lit}");
    }

    #[test]
    fn sheet_layout() {
        let tiles: Vec<_> = (0..5)
            .map(|i| (RgbImage::from_pixel(64, 48, palette(i)), format!("{i}")))
            .collect();
        let s = contact_sheet(&tiles, 3, 32);
        assert_eq!(s.dimensions(), (3 * 36 + 4, 2 * (24 + 4) + 4));
    }
}
