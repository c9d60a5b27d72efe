//! Anchor boxes for one feature level, exactly as torchvision's `AnchorGenerator` makes them.

use serde::{Deserialize, Serialize};

use crate::primitives::BBox;

/// Anchor sizes (square side in pixels) and aspect ratios (height / width) at one stride.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AnchorSpec {
    pub sizes: Vec<f32>,
    pub aspect_ratios: Vec<f32>,
}

impl AnchorSpec {
    /// Anchors per feature-map cell.
    pub fn per_cell(&self) -> usize {
        self.sizes.len() * self.aspect_ratios.len()
    }

    /// Cell anchors centred on the origin, ratio-major, rounded half-to-even like `torch.round`.
    pub fn cell_anchors(&self) -> Vec<[f32; 4]> {
        let mut out = Vec::with_capacity(self.per_cell());
        for &r in &self.aspect_ratios {
            let hr = r.sqrt();
            let wr = 1.0 / hr;
            for &s in &self.sizes {
                let (w, h) = (wr * s, hr * s);
                out.push([
                    (-w / 2.0).round_ties_even(),
                    (-h / 2.0).round_ties_even(),
                    (w / 2.0).round_ties_even(),
                    (h / 2.0).round_ties_even(),
                ]);
            }
        }
        out
    }

    /// All anchors of a `feat_h × feat_w` map over an `image_h × image_w` (padded) input:
    /// cell-major (row, then column), then the cell anchors, which is the order the RPN head
    /// emits its outputs in. The stride is the integer ratio of the sizes, as in torchvision.
    pub fn grid(&self, image_h: usize, image_w: usize, feat_h: usize, feat_w: usize) -> Vec<BBox> {
        let sy = (image_h / feat_h.max(1)) as f32;
        let sx = (image_w / feat_w.max(1)) as f32;
        let cell = self.cell_anchors();
        let mut out = Vec::with_capacity(feat_h * feat_w * cell.len());
        for y in 0..feat_h {
            for x in 0..feat_w {
                let (ox, oy) = (x as f32 * sx, y as f32 * sy);
                for a in &cell {
                    out.push(BBox::new(a[0] + ox, a[1] + oy, a[2] + ox, a[3] + oy));
                }
            }
        }
        out
    }
}

impl Default for AnchorSpec {
    /// Four scales over an octave apart and three shapes cover objects from about 20 px to
    /// 360 px on the stride-16 map, the range of handheld objects in a 640×480 view.
    fn default() -> Self {
        Self {
            sizes: vec![32.0, 64.0, 128.0, 256.0],
            aspect_ratios: vec![0.5, 1.0, 2.0],
        }
    }
}
