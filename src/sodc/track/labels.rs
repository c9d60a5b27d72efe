//! Masks at the video's size ↔ soft labels on the descriptor grid.

use crate::primitives::{BBox, Mask};

use super::features::CELL;

/// How the stride-8 grid of the analysed image lies over the output frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Grid {
    pub gw: usize,
    pub gh: usize,
    /// Output (video / mask) size.
    pub out_w: u32,
    pub out_h: u32,
    /// Analysis pixels per output pixel.
    pub sx: f32,
    pub sy: f32,
}

impl Grid {
    pub fn new(gw: usize, gh: usize, analysis: (u32, u32), out: (u32, u32)) -> Self {
        Self {
            gw,
            gh,
            out_w: out.0,
            out_h: out.1,
            sx: analysis.0 as f32 / out.0 as f32,
            sy: analysis.1 as f32 / out.1 as f32,
        }
    }

    pub fn cells(&self) -> usize {
        self.gw * self.gh
    }

    /// Cell column of output pixel column `x` (by pixel centre).
    fn col(&self, x: u32) -> usize {
        ((((x as f32 + 0.5) * self.sx) / CELL as f32) as usize).min(self.gw - 1)
    }

    fn row(&self, y: u32) -> usize {
        ((((y as f32 + 0.5) * self.sy) / CELL as f32) as usize).min(self.gh - 1)
    }

    /// Output-pixel box of a cell range `[c0, c1) × [r0, r1)`.
    pub fn cell_box(&self, c0: usize, r0: usize, c1: usize, r1: usize) -> BBox {
        let k = CELL as f32;
        BBox::new(
            c0 as f32 * k / self.sx,
            r0 as f32 * k / self.sy,
            c1 as f32 * k / self.sx,
            r1 as f32 * k / self.sy,
        )
        .clamp(self.out_w as f32, self.out_h as f32)
    }

    /// Share of each cell covered by `mask` (cells outside the frame get 0).
    pub fn labels_from_mask(&self, mask: &Mask) -> Vec<f32> {
        let mut on = vec![0u32; self.cells()];
        let mut all = vec![0u32; self.cells()];
        let cols: Vec<usize> = (0..self.out_w).map(|x| self.col(x)).collect();
        for y in 0..self.out_h {
            let r = self.row(y) * self.gw;
            for (x, &c) in cols.iter().enumerate() {
                all[r + c] += 1;
                if mask.get(x as u32, y) {
                    on[r + c] += 1;
                }
            }
        }
        on.iter()
            .zip(&all)
            .map(|(&o, &a)| if a == 0 { 0.0 } else { o as f32 / a as f32 })
            .collect()
    }

    /// Bilinear upsampling of soft labels to the output frame, thresholded. Only the box of the
    /// cells above the threshold (plus one cell) is visited: an interpolated value can exceed the
    /// threshold only next to a cell that does.
    pub fn mask_from_labels(&self, labels: &[f32], threshold: f32) -> Mask {
        let mut m = Mask::new(self.out_w, self.out_h);
        let Some((c0, r0, c1, r1)) = self.support(labels, threshold) else {
            return m;
        };
        let b = self.cell_box(c0.saturating_sub(1), r0.saturating_sub(1), c1 + 1, r1 + 1);
        let (x0, y0) = (b.x0.floor() as u32, b.y0.floor() as u32);
        let (x1, y1) = (
            (b.x1.ceil() as u32).min(self.out_w),
            (b.y1.ceil() as u32).min(self.out_h),
        );
        let k = CELL as f32;
        let taps = |p: u32, s: f32, n: usize| -> (usize, usize, f32) {
            let g = ((p as f32 + 0.5) * s / k - 0.5).max(0.0);
            let i0 = (g.floor() as usize).min(n - 1);
            let i1 = (i0 + 1).min(n - 1);
            (i0, i1, g - i0 as f32)
        };
        let xs: Vec<_> = (x0..x1).map(|x| taps(x, self.sx, self.gw)).collect();
        for y in y0..y1 {
            let (ya, yb, ay) = taps(y, self.sy, self.gh);
            let ra = &labels[ya * self.gw..(ya + 1) * self.gw];
            let rb = &labels[yb * self.gw..(yb + 1) * self.gw];
            for (x, &(xa, xb, ax)) in (x0..x1).zip(&xs) {
                let top = ra[xa] + (ra[xb] - ra[xa]) * ax;
                let bot = rb[xa] + (rb[xb] - rb[xa]) * ax;
                if top + (bot - top) * ay > threshold {
                    m.set(x, y, true);
                }
            }
        }
        m
    }

    /// Cell box `(c0, r0, c1, r1)` (exclusive ends) of the cells above `threshold`.
    pub fn support(&self, labels: &[f32], threshold: f32) -> Option<(usize, usize, usize, usize)> {
        let (mut c0, mut r0, mut c1, mut r1) = (usize::MAX, usize::MAX, 0, 0);
        for (i, &v) in labels.iter().enumerate() {
            if v > threshold {
                let (c, r) = (i % self.gw, i / self.gw);
                c0 = c0.min(c);
                r0 = r0.min(r);
                c1 = c1.max(c + 1);
                r1 = r1.max(r + 1);
            }
        }
        (c0 != usize::MAX).then_some((c0, r0, c1, r1))
    }
}

/// Labels of a `gw × gh` grid averaged onto the grid twice as coarse ([`FrameFeatures::pooled2`]).
///
/// [`FrameFeatures::pooled2`]: super::features::FrameFeatures::pooled2
pub fn pool2(labels: &[f32], gw: usize, gh: usize) -> Vec<f32> {
    let cw = gw.div_ceil(2);
    let mut sum = vec![0f32; cw * gh.div_ceil(2)];
    let mut cnt = vec![0f32; sum.len()];
    for y in 0..gh {
        for x in 0..gw {
            let j = (y / 2) * cw + x / 2;
            sum[j] += labels[y * gw + x];
            cnt[j] += 1.0;
        }
    }
    sum.iter().zip(&cnt).map(|(s, c)| s / c.max(1.0)).collect()
}

/// Coarse labels back on the `gw × gh` grid, each coarse cell over its 2×2 fine cells (the
/// inverse of [`pool2`]). Not interpolated: a blurred edge would shrink the mask at the
/// threshold, and propagation cannot grow it back afterwards.
pub fn unpool2(coarse: &[f32], gw: usize, gh: usize) -> Vec<f32> {
    let cw = gw.div_ceil(2);
    debug_assert_eq!(coarse.len(), cw * gh.div_ceil(2));
    let mut out = vec![0f32; gw * gh];
    for y in 0..gh {
        for x in 0..gw {
            out[y * gw + x] = coarse[(y / 2) * cw + x / 2];
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_mask_round_trips_through_the_grid() {
        // 854×480 analysed at the same size: 864×480 padded → 108×60 cells.
        let g = Grid::new(108, 60, (854, 480), (854, 480));
        let b = BBox::new(200.0, 100.0, 400.0, 300.0);
        let m = Mask::from_box(854, 480, &b);
        let l = g.labels_from_mask(&m);
        assert_eq!(l[(100 / 8 + 2) * 108 + 200 / 8 + 2], 1.0);
        assert_eq!(l[5 * 108 + 5], 0.0);
        // Cells past the image's right edge (x ≥ 856) have no pixels.
        assert_eq!(l[107], 0.0);
        let back = g.mask_from_labels(&l, 0.5);
        assert!(back.iou(&m).unwrap() > 0.97, "{}", back.iou(&m).unwrap());
    }

    #[test]
    fn scaled_analysis_maps_back_to_the_output_size() {
        // Output 1280×720 analysed at 640×360 (grid 80×45 after padding to 640×384 → 80×48).
        let g = Grid::new(80, 48, (640, 360), (1280, 720));
        let m = Mask::from_box(1280, 720, &BBox::new(320.0, 160.0, 640.0, 480.0));
        let l = g.labels_from_mask(&m);
        let c = (160 / 16 + 3) * 80 + 320 / 16 + 3;
        assert_eq!(l[c], 1.0);
        let back = g.mask_from_labels(&l, 0.5);
        assert_eq!((back.width(), back.height()), (1280, 720));
        assert!(back.iou(&m).unwrap() > 0.95);
        assert!(g.mask_from_labels(&vec![0.0; 80 * 48], 0.5).is_empty());
    }

    #[test]
    fn pooling_and_unpooling_keep_a_blob() {
        // 5×3 cells: odd sizes leave a partial coarse cell at the edges.
        let mut l = vec![0f32; 15];
        for i in [0, 1, 5, 6, 4] {
            l[i] = 1.0;
        }
        let c = pool2(&l, 5, 3);
        assert_eq!(c, vec![1.0, 0.0, 0.5, 0.0, 0.0, 0.0]);
        let back = unpool2(&c, 5, 3);
        assert_eq!(&back[..5], &[1.0, 1.0, 0.0, 0.0, 0.5]);
        assert_eq!(&back[10..], &[0.0; 5]);
    }
}
