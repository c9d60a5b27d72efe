//! Ground-truth overlays and contact sheets, for looking at what was generated.

use image::{Rgb, RgbImage};

use crate::primitives::Mask;
use crate::primitives::draw::{contact_sheet, draw_labeled_box, overlay_mask, palette};

use super::gt::{FrameGt, HeldBy, ObjectInfo, Role};

/// Draw masks and boxes of manipulated objects, boxes of the others, and hand boxes with their
/// 21 landmarks.
pub fn draw_frame_gt(img: &mut RgbImage, objects: &[ObjectInfo], f: &FrameGt) {
    for o in &f.objects {
        let Some(b) = o.bbox else { continue };
        let Some(info) = objects.get(o.id as usize) else {
            continue;
        };
        let color = match info.role {
            Role::Manipulated => palette(o.id as usize),
            Role::Tray => Rgb([200, 200, 200]),
            _ => Rgb([90, 90, 90]),
        };
        if info.role == Role::Manipulated
            && let Ok(m) = Mask::from_coco(&o.mask)
        {
            overlay_mask(img, &m, color, 0.35);
        }
        let held = match o.held_by {
            HeldBy::None => "",
            HeldBy::Left => " L",
            HeldBy::Right => " R",
        };
        let label = match info.role {
            Role::Manipulated => format!("{}{} {:.0}%", o.id, held, o.visible_fraction * 100.0),
            _ => info.name.clone(),
        };
        draw_labeled_box(img, &b, &label, color);
    }
    for h in &f.hands {
        if let Some(b) = h.bbox {
            draw_labeled_box(
                img,
                &b,
                &format!("{:?}", h.side).to_lowercase(),
                Rgb([255, 255, 255]),
            );
        }
        for k in &h.keypoints {
            let (x, y) = (k[0].round() as i64, k[1].round() as i64);
            for (dx, dy) in [(0, 0), (1, 0), (0, 1), (-1, 0), (0, -1)] {
                let (px, py) = (x + dx, y + dy);
                if px >= 0 && py >= 0 && (px as u32) < img.width() && (py as u32) < img.height() {
                    img.put_pixel(px as u32, py as u32, Rgb([255, 255, 0]));
                }
            }
        }
    }
}

/// Four columns of 320-pixel-wide tiles.
pub fn sheet(tiles: &[(RgbImage, String)]) -> RgbImage {
    contact_sheet(tiles, 4, 320)
}
