//! Contact sheets of seeds: a crop of the frame around each seed with its mask, its box, and
//! the hands seen in that frame — for a person to judge a seeder at a glance.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use anyhow::Result;
use image::{Rgb, RgbImage};

use super::SeedSet;
use super::frames::SeedVideo;
use crate::primitives::{BBox, Mask, Side, draw};
use crate::util;

/// Write a sheet of at most `max_tiles` seeds, spread evenly over the seed list.
pub fn write_seed_sheet(
    set: &SeedSet,
    video: &SeedVideo,
    max_tiles: usize,
    path: &Path,
) -> Result<()> {
    let picks: Vec<usize> = draw::evenly_spaced(set.seeds.len(), max_tiles);
    let mut by_frame: BTreeMap<u32, Vec<usize>> = BTreeMap::new();
    for &i in &picks {
        by_frame.entry(set.seeds[i].frame).or_default().push(i);
    }
    let positions: BTreeSet<u32> = by_frame.keys().copied().collect();
    let mut tiles: Vec<(usize, RgbImage, String)> = Vec::new();
    if !positions.is_empty() {
        for f in video.frames_at(&positions)? {
            let (pos, img) = f?;
            for &i in &by_frame[&pos] {
                let (tile, caption) = seed_tile(set, i, &img)?;
                tiles.push((i, tile, caption));
            }
        }
    }
    tiles.sort_by_key(|t| t.0);
    let mut tiles: Vec<(RgbImage, String)> = tiles.into_iter().map(|t| (t.1, t.2)).collect();
    if tiles.is_empty() {
        let mut img = RgbImage::from_pixel(320, 60, Rgb([32, 32, 32]));
        draw::draw_text(
            &mut img,
            8,
            24,
            "no seeds",
            Rgb([255, 255, 255]),
            Rgb([32, 32, 32]),
            2,
        );
        tiles.push((img, String::new()));
    }
    let cols = (tiles.len() as f64).sqrt().ceil().clamp(1.0, 6.0) as usize;
    let sheet = draw::contact_sheet(&tiles, cols, 240);
    util::save_image(path, &sheet)
}

/// The crop around seed `i` with its mask, box and the frame's hand boxes drawn in.
pub fn seed_tile(set: &SeedSet, i: usize, img: &RgbImage) -> Result<(RgbImage, String)> {
    let s = &set.seeds[i];
    let (w, h) = img.dimensions();
    let colour = match s.hand {
        Some(Side::Left) => draw::palette(2),
        Some(Side::Right) => draw::palette(0),
        None => draw::palette(1),
    };
    let mut vis = img.clone();
    if let Some(m) = &s.mask {
        draw::overlay_mask(&mut vis, &Mask::from_coco(m)?, colour, 0.5);
    }
    let hands: Vec<BBox> = set
        .hands
        .iter()
        .filter(|hb| hb.frame == s.frame)
        .map(|hb| hb.bbox)
        .collect();
    for hb in &hands {
        draw::draw_box(&mut vis, hb, Rgb([255, 255, 255]), 1);
    }
    draw::draw_box(&mut vis, &s.bbox, colour, 2);
    // The seed and the nearest hand, with a margin.
    let mut region = s.bbox;
    if let Some(hb) = hands.iter().min_by(|a, b| {
        let d = |x: &BBox| {
            let (cx, cy) = x.center();
            let (sx, sy) = s.bbox.center();
            (cx - sx).powi(2) + (cy - sy).powi(2)
        };
        d(a).total_cmp(&d(b))
    }) {
        region = region.union_box(hb);
    }
    let margin = 0.25 * region.width().max(region.height()).max(96.0);
    let r = region.expand(margin).clamp(w as f32, h as f32);
    let (x0, y0) = (r.x0 as u32, r.y0 as u32);
    let (cw, ch) = ((r.width() as u32).max(1), (r.height() as u32).max(1));
    let tile = image::imageops::crop_imm(&vis, x0, y0, cw.min(w - x0), ch.min(h - y0)).to_image();
    let side = match s.hand {
        Some(Side::Left) => "L",
        Some(Side::Right) => "R",
        None => "-",
    };
    let caption = format!("f{} {side} {:.2}", set.source_frame(s.frame), s.score);
    Ok((tile, caption))
}
