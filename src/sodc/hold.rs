//! SODC step 4c (not in the paper): an object resting in place is kept through the frames its
//! trackers lost it in, as long as its pixels are still there.
//!
//! A hand working next to a resting object covers it for a few frames; label propagation then
//! loses it, and its seeds (views in the hand) no longer match its resting pose, so its items
//! stop at the first occlusion although the object lies in plain view for the rest of the video.
//! With the camera still, as a robot watching a demonstration is, "the object is still there" is
//! a pixel test: a frame with no item of the object takes the mask of its last still item before
//! (or first after) the gap, cut to the pixels that have not changed since. A moved object leaves
//! the table behind, a hand over it changes its pixels, and a moving camera changes everything,
//! so in all three cases nothing is added. The same test restores an item that shrank to a part
//! of the object while it lay still ([`HoldParams::max_shrink`]).

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::time::Instant;

use anyhow::{Context, Result, ensure};
use image::{GrayImage, Luma, RgbImage};
use imageproc::region_labelling::{Connectivity, connected_components};
use serde::{Deserialize, Serialize};

use super::assemble::{DatasetItem, ObjectFrameStats, keep_main_pieces, series_of};
use crate::primitives::{BBox, Mask};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct HoldParams {
    pub enabled: bool,
    /// A reference item is *still*: the object's items of the `still_frames` frames before it
    /// (after it, for a gap that precedes it) exist and keep box IoU ≥ `stable_iou` with it.
    pub still_frames: usize,
    pub stable_iou: f32,
    /// The reference is the newest still item among the last `lookback` items before the gap:
    /// the items just before a loss are often the object already half covered.
    pub lookback: usize,
    /// A pixel is unchanged when its mean absolute RGB difference from the reference frame is at
    /// most this share of full scale (video coding noise on a still scene stays well under it).
    pub max_diff: f32,
    /// A gap frame gets an item when at least this share of the reference mask is unchanged.
    pub min_unchanged: f32,
    /// An object whose first items are already in the hand (its trackers lost it at the lift,
    /// going backwards) has no still item before them. The place it was taken from is where
    /// frame 0 differs from a still frame after it left: within the first item's box grown by
    /// `lift_margin` of its longer side on each side, searched up to `lift_search` frames after
    /// that item. That footprint becomes a still reference at frame 0 (0: no search).
    pub lift_search: u32,
    pub lift_margin: f32,
    /// An item whose box has under this share of the area of a still item's box (within
    /// `lookback` items on either side) and lies inside it is *shrunk*: the trackers kept only
    /// part of a resting object, often when a track with a partial mask joined the vote. It is
    /// tested like a gap against that still item and replaced by what passes (0: never).
    /// Parameter files without it get the default (the struct's `serde(default)`).
    pub max_shrink: f32,
}

impl Default for HoldParams {
    fn default() -> Self {
        Self {
            enabled: true,
            still_frames: 3,
            stable_iou: 0.85,
            lookback: 10,
            // On 10 synthetic demonstrations (oracle seeds): 0.06 / 0.08 / 0.1 / 0.15 held
            // 119 / 126 / 131 / 151 object-frames, mean recall +0.019 / +0.020 / +0.022 /
            // +0.025, precision unchanged or up on each scene (docs/sodc/tracking.md). 0.1 of
            // full scale, not more: the test is what tells a still object from the table left
            // when it was taken, and a looser one accepts a table close to the object's colour.
            max_diff: 0.1,
            min_unchanged: 0.5,
            lift_search: 30,
            lift_margin: 1.0,
            max_shrink: 0.8,
        }
    }
}

impl HoldParams {
    pub fn validate(&self) -> Result<()> {
        crate::util::ensure_fractions(
            "hold",
            &[
                ("stable_iou", self.stable_iou),
                ("max_diff", self.max_diff),
                ("min_unchanged", self.min_unchanged),
                ("max_shrink", self.max_shrink),
            ],
        )?;
        ensure!(
            self.lift_margin >= 0.0 && self.lift_margin.is_finite(),
            "hold parameter lift_margin must be ≥ 0 (got {})",
            self.lift_margin
        );
        ensure!(
            self.lookback >= 1,
            "hold parameter lookback must be at least 1 (got 0)"
        );
        Ok(())
    }
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct HoldStats {
    /// Object-frames without an item that had a still reference on either side.
    pub candidates: usize,
    /// Of those, the ones that got an item.
    pub held: usize,
    /// Shrunk items (see [`HoldParams::max_shrink`]) that had a still reference, and the ones
    /// replaced by its unchanged pixels.
    #[serde(default)]
    pub shrunk: usize,
    #[serde(default)]
    pub restored: usize,
    /// Objects whose place before their first (held) items was found from the lift: each adds
    /// an item at frame 0, counted here and not in `held`.
    pub lift_footprints: usize,
    pub ms: f64,
}

/// One object-frame without an item (or with a shrunk one, `replace`), and the items (indices)
/// that may stand in for it.
struct Gap {
    frame: u32,
    label: u32,
    refs: Vec<usize>,
    replace: Option<usize>,
}

/// How many of the frames next to `items[ids[k]]`, looking `dir` (−1: earlier frames, +1:
/// later) along the object's items `ids` (in frame order), have an item whose box keeps IoU ≥
/// `stable_iou` with it, without a break; at most `limit`.
fn steady(
    items: &[DatasetItem],
    ids: &[usize],
    k: usize,
    dir: isize,
    limit: usize,
    p: &HoldParams,
) -> usize {
    let it = &items[ids[k]];
    (1..=limit)
        .take_while(|&d| {
            let j = k as isize + dir * d as isize;
            let Some(&o) = usize::try_from(j).ok().and_then(|j| ids.get(j)) else {
                return false;
            };
            let o = &items[o];
            o.frame as i64 == it.frame as i64 + dir as i64 * d as i64
                && o.bbox.iou(&it.bbox) >= p.stable_iou
        })
        .count()
}

/// Whether `items[ids[k]]` is still, looking `dir` (−1: earlier frames, +1: later) along the
/// object's items `ids` (in frame order).
fn is_still(
    items: &[DatasetItem],
    ids: &[usize],
    k: usize,
    dir: isize,
    anchors: &BTreeSet<usize>,
    p: &HoldParams,
) -> bool {
    anchors.contains(&ids[k]) || steady(items, ids, k, dir, p.still_frames, p) == p.still_frames
}

/// The gaps of every object over frames `0..num_frames`, with their still references.
fn plan(
    items: &[DatasetItem],
    num_frames: u32,
    anchors: &BTreeSet<usize>,
    p: &HoldParams,
) -> Vec<Gap> {
    let mut out = Vec::new();
    for ids in &series_of(items) {
        let label = items[ids[0]].label;
        // For each position k (items before = ids[..k]), the still reference looking back ...
        let before = |k: usize| {
            (k.saturating_sub(p.lookback)..k)
                .rev()
                .find(|&j| is_still(items, ids, j, -1, anchors, p))
        };
        // ... and the still reference looking ahead (items after = ids[k..]).
        let after = |k: usize| {
            (k..(k + p.lookback).min(ids.len())).find(|&j| is_still(items, ids, j, 1, anchors, p))
        };
        let mut k = 0;
        for frame in 0..num_frames {
            while k < ids.len() && items[ids[k]].frame < frame {
                k += 1;
            }
            if k < ids.len() && items[ids[k]].frame == frame {
                continue;
            }
            let refs: Vec<usize> = before(k)
                .into_iter()
                .chain(after(k))
                .map(|j| ids[j])
                .collect();
            if !refs.is_empty() {
                out.push(Gap {
                    frame,
                    label,
                    refs,
                    replace: None,
                });
            }
        }
        if p.max_shrink > 0.0 {
            out.extend(shrunk(items, ids, anchors, p));
        }
    }
    out
}

/// The shrunk items of one object's items `ids`, each with the nearest still item on either
/// side whose box holds it and is larger by the factor.
fn shrunk(
    items: &[DatasetItem],
    ids: &[usize],
    anchors: &BTreeSet<usize>,
    p: &HoldParams,
) -> Vec<Gap> {
    let still: Vec<bool> = (0..ids.len())
        .map(|j| is_still(items, ids, j, -1, anchors, p) || is_still(items, ids, j, 1, anchors, p))
        .collect();
    // How long each box lasts: the frames around it, without a break, whose boxes keep IoU ≥
    // `stable_iou` with it. A reference must last at least as long as the item it replaces:
    // the trackers also merge a resting object with its neighbour for a while, and a long run
    // of a smaller box is then the object and the short larger one the mistake.
    let run: Vec<usize> = (0..ids.len())
        .map(|k| {
            1 + steady(items, ids, k, -1, ids.len(), p) + steady(items, ids, k, 1, ids.len(), p)
        })
        .collect();
    let holds = |k: usize, j: usize| {
        let (it, r) = (&items[ids[k]].bbox, &items[ids[j]].bbox);
        still[j]
            && run[j] >= run[k]
            && it.area() < p.max_shrink * r.area()
            && it.intersection(r) >= 0.9 * it.area()
    };
    let mut out = Vec::new();
    for k in 0..ids.len() {
        let before = (k.saturating_sub(p.lookback)..k)
            .rev()
            .find(|&j| holds(k, j));
        let after = (k + 1..(k + 1 + p.lookback).min(ids.len())).find(|&j| holds(k, j));
        let refs: Vec<usize> = before.into_iter().chain(after).map(|j| ids[j]).collect();
        if !refs.is_empty() {
            let it = &items[ids[k]];
            out.push(Gap {
                frame: it.frame,
                label: it.label,
                refs,
                replace: Some(ids[k]),
            });
        }
    }
    out
}

/// Pixel box of `b`, clamped to the frame.
fn pixel_box(b: &BBox, w: u32, h: u32) -> PixelBox {
    let x0 = (b.x0.floor().max(0.0) as u32).min(w);
    let y0 = (b.y0.floor().max(0.0) as u32).min(h);
    let x1 = (b.x1.ceil().max(0.0) as u32).clamp(x0, w);
    let y1 = (b.y1.ceil().max(0.0) as u32).clamp(y0, h);
    (x0, y0, x1, y1)
}

/// Pixel box (x0, y0, x1, y1), exclusive ends.
type PixelBox = (u32, u32, u32, u32);

/// The RGB pixels of each box of `cuts[frame]`, from the frames `read` yields, keyed by
/// (frame, key).
fn read_crops<I>(
    read: &impl Fn(&BTreeSet<u32>) -> Result<I>,
    cuts: &BTreeMap<u32, BTreeMap<usize, PixelBox>>,
    (width, height): (u32, u32),
) -> Result<HashMap<(u32, usize), Vec<u8>>>
where
    I: Iterator<Item = Result<(u32, RgbImage)>>,
{
    let need: BTreeSet<u32> = cuts.keys().copied().collect();
    let mut crops = HashMap::new();
    for f in read(&need)? {
        let (i, img) = f?;
        let Some(boxes) = cuts.get(&i) else { continue };
        ensure!(
            img.width() == width && img.height() == height,
            "frame {i} is {}x{}, the items' video {width}x{height}",
            img.width(),
            img.height()
        );
        for (&k, &(x0, y0, x1, y1)) in boxes {
            let mut v = Vec::with_capacity(((x1 - x0) * (y1 - y0) * 3) as usize);
            for y in y0..y1 {
                for x in x0..x1 {
                    v.extend_from_slice(&img.get_pixel(x, y).0);
                }
            }
            crops.insert((i, k), v);
        }
        if need.last() == Some(&i) {
            break;
        }
    }
    Ok(crops)
}

/// Whether two RGB pixels differ by more than `limit` (sum of absolute channel differences).
fn changed(a: &[u8], b: &[u8], limit: u32) -> bool {
    a.iter()
        .zip(b)
        .map(|(&u, &v)| u.abs_diff(v) as u32)
        .sum::<u32>()
        > limit
}

/// Clears the pieces of `m` (set pixels inside `region`, binned into `cell`×`cell` cells that
/// join when they touch) that have no cell overlapping `b`.
fn keep_pieces_touching(m: &mut Mask, (x0, y0, x1, y1): PixelBox, cell: u32, b: &BBox) {
    let (gw, gh) = ((x1 - x0).div_ceil(cell), (y1 - y0).div_ceil(cell));
    let mut grid = GrayImage::new(gw, gh);
    for y in y0..y1 {
        for x in x0..x1 {
            if m.get(x, y) {
                grid.put_pixel((x - x0) / cell, (y - y0) / cell, Luma([255]));
            }
        }
    }
    let labels = connected_components(&grid, Connectivity::Eight, Luma([0u8]));
    let mut keep = BTreeSet::new();
    for gy in 0..gh {
        for gx in 0..gw {
            let l = labels.get_pixel(gx, gy).0[0];
            let c = BBox::new(
                (x0 + gx * cell) as f32,
                (y0 + gy * cell) as f32,
                (x0 + (gx + 1) * cell) as f32,
                (y0 + (gy + 1) * cell) as f32,
            );
            if l > 0 && c.intersection(b) > 0.0 {
                keep.insert(l);
            }
        }
    }
    for y in y0..y1 {
        for x in x0..x1 {
            if m.get(x, y)
                && !keep.contains(&labels.get_pixel((x - x0) / cell, (y - y0) / cell).0[0])
            {
                m.set(x, y, false);
            }
        }
    }
}

/// For each object whose first item is not still (already in the hand), the place it was taken
/// from, as an item at frame 0 (see [`HoldParams::lift_search`]).
#[allow(clippy::too_many_arguments)]
fn lift_footprints<I>(
    items: &[DatasetItem],
    num_frames: u32,
    (width, height): (u32, u32),
    cell: u32,
    limit: u32,
    exclusive_iou: f64,
    read: &impl Fn(&BTreeSet<u32>) -> Result<I>,
    p: &HoldParams,
) -> Result<Vec<DatasetItem>>
where
    I: Iterator<Item = Result<(u32, RgbImage)>>,
{
    if p.lift_search == 0 || num_frames < 3 {
        return Ok(Vec::new());
    }
    // Per object: its first item, the region, and the frames to look for a still, emptied place.
    let mut cands: Vec<(usize, PixelBox, Vec<u32>)> = Vec::new();
    let none = BTreeSet::new();
    for ids in &series_of(items) {
        let first = &items[ids[0]];
        if first.frame == 0 || is_still(items, ids, 0, 1, &none, p) {
            continue;
        }
        let b = &first.bbox;
        let region = b
            .expand(p.lift_margin * b.width().max(b.height()))
            .clamp(width as f32, height as f32);
        let last = (first.frame + p.lift_search).min(num_frames - 3);
        let Some(moved) = ids
            .iter()
            .map(|&i| &items[i])
            .find(|it| it.frame > first.frame && it.bbox.intersection(&region) <= 0.0)
            .map(|it| it.frame)
            .filter(|&f| f <= last)
        else {
            continue;
        };
        cands.push((
            ids[0],
            pixel_box(&region, width, height),
            (moved..=last).collect(),
        ));
    }
    if cands.is_empty() {
        return Ok(Vec::new());
    }
    let mut cuts: BTreeMap<u32, BTreeMap<usize, PixelBox>> = BTreeMap::new();
    for (k, (_, r, frames)) in cands.iter().enumerate() {
        cuts.entry(0).or_default().insert(k, *r);
        for &f in frames {
            cuts.entry(f).or_default().insert(k, *r);
            cuts.entry(f + 2).or_default().insert(k, *r);
        }
    }
    let crops = read_crops(read, &cuts, (width, height))?;
    let mut out: Vec<DatasetItem> = Vec::new();
    for (k, (first, (x0, y0, x1, y1), frames)) in cands.iter().enumerate() {
        let crop = |f: u32| crops.get(&(f, k)).map(Vec::as_slice);
        let n = ((x1 - x0) * (y1 - y0)) as usize;
        let n_changed = |a: &[u8], b: &[u8]| {
            a.chunks_exact(3)
                .zip(b.chunks_exact(3))
                .filter(|(u, v)| changed(u, v, limit))
                .count()
        };
        let it = &items[*first];
        let first_area = Mask::from_coco(&it.mask)
            .with_context(|| format!("item of object {} frame {}", it.label, it.frame))?
            .area();
        let bw = (x1 - x0) as usize;
        // The footprint against each frame after the lift whose region stays put over the next
        // two (no hand passing through), until one lies wholly inside the region: a hand or
        // arm at its edge still counts as a change there, and a later frame is clear of it.
        let footprint = |f: u32| -> Option<(Mask, BBox)> {
            let (a, z, z2) = (crop(0)?, crop(f)?, crop(f + 2)?);
            if n_changed(z, z2) * 50 > n {
                return None;
            }
            let mut m = Mask::new(width, height);
            for (i, (u, v)) in a.chunks_exact(3).zip(z.chunks_exact(3)).enumerate() {
                if changed(u, v, limit) {
                    m.set(x0 + (i % bw) as u32, y0 + (i / bw) as u32, true);
                }
            }
            // Other changes in the region (a neighbour the hand moved, the arm) are pieces of
            // their own; the place is the piece under the first item.
            keep_pieces_touching(&mut m, (*x0, *y0, *x1, *y1), cell, &it.bbox);
            let bbox = m.bbox()?;
            // Cut by the region's edge inside the frame: the region missed part of the place.
            let cut = (bbox.x0 <= *x0 as f32 && *x0 > 0)
                || (bbox.y0 <= *y0 as f32 && *y0 > 0)
                || (bbox.x1 >= *x1 as f32 && *x1 < width)
                || (bbox.y1 >= *y1 as f32 && *y1 < height);
            let ok = !cut && bbox.intersection(&it.bbox) > 0.0 && 2 * m.area() >= first_area;

            ok.then_some((m, bbox))
        };
        let Some((m, bbox)) = frames.iter().find_map(|&f| footprint(f)) else {
            continue;
        };
        let clash = items
            .iter()
            .chain(&out)
            .any(|o| o.frame == 0 && o.bbox.iou(&bbox) as f64 > exclusive_iou);
        if clash {
            continue;
        }
        out.push(DatasetItem {
            frame: 0,
            label: it.label,
            bbox,
            mask: m.to_coco(),
            support: it.support,
            score: it.score,
        });
    }
    Ok(out)
}

/// Step 4c over `items` (frames `0..num_frames`, `width × height`): adds an item for every
/// object-frame the test above passes, then sorts the items by frame and label. `read` gets the
/// frame numbers needed and yields at least those frames, in increasing order; only the pixels
/// inside reference boxes are kept. `stats`, when given, gets each object's `held` count.
/// `exclusive_iou` is step 4's: an item overlapping another object's item in its frame more
/// than that is not added.
#[allow(clippy::too_many_arguments)]
pub fn hold_from_frames<I>(
    items: &mut Vec<DatasetItem>,
    stats: Option<&mut [ObjectFrameStats]>,
    num_frames: u32,
    (width, height): (u32, u32),
    piece_gap: f64,
    exclusive_iou: f64,
    read: impl Fn(&BTreeSet<u32>) -> Result<I>,
    p: &HoldParams,
) -> Result<HoldStats>
where
    I: Iterator<Item = Result<(u32, RgbImage)>>,
{
    p.validate()?;
    let t0 = Instant::now();
    if !p.enabled {
        return Ok(HoldStats::default());
    }
    let cell = ((piece_gap * width.max(height) as f64).round() as u32).max(1);
    let limit = (p.max_diff * 255.0 * 3.0).round() as u32;
    let lifted = lift_footprints(
        items,
        num_frames,
        (width, height),
        cell,
        limit,
        exclusive_iou,
        &read,
        p,
    )?;
    let mut anchors = BTreeSet::new();
    for it in lifted {
        anchors.insert(items.len());
        items.push(it);
    }
    let gaps = plan(items, num_frames, &anchors, p);
    let mut st = HoldStats {
        candidates: gaps.iter().filter(|g| g.replace.is_none()).count(),
        shrunk: gaps.iter().filter(|g| g.replace.is_some()).count(),
        lift_footprints: anchors.len(),
        ..Default::default()
    };
    // Which reference boxes to cut from which frame.
    let mut cuts: BTreeMap<u32, BTreeMap<usize, PixelBox>> = BTreeMap::new();
    for g in &gaps {
        for &r in &g.refs {
            let b = pixel_box(&items[r].bbox, width, height);
            cuts.entry(g.frame).or_default().insert(r, b);
            cuts.entry(items[r].frame).or_default().insert(r, b);
        }
    }
    let crops = if gaps.is_empty() {
        HashMap::new()
    } else {
        read_crops(&read, &cuts, (width, height))?
    };
    let mut masks: HashMap<usize, Mask> = HashMap::new();
    let mut by_frame: HashMap<u32, Vec<(usize, BBox)>> = HashMap::new();
    for (i, it) in items.iter().enumerate() {
        by_frame.entry(it.frame).or_default().push((i, it.bbox));
    }
    let mut added = Vec::new();
    let mut restored: Vec<(usize, DatasetItem)> = Vec::new();
    for g in &gaps {
        let mut best: Option<(f64, Mask, usize)> = None;
        for &r in &g.refs {
            let rf = items[r].frame;
            let (Some(now), Some(then)) = (crops.get(&(g.frame, r)), crops.get(&(rf, r))) else {
                anyhow::bail!("step 4c: frame {} or {rf} was not read", g.frame);
            };
            let m = match masks.get(&r) {
                Some(m) => m,
                None => {
                    let m = Mask::from_coco(&items[r].mask)
                        .with_context(|| format!("item of object {} frame {rf}", items[r].label))?;
                    masks.entry(r).or_insert(m)
                }
            };
            let (x0, y0, x1, _) = pixel_box(&items[r].bbox, width, height);
            let bw = (x1 - x0) as usize;
            let mut kept = Mask::new(width, height);
            let (mut total, mut same) = (0u64, 0u64);
            for (k, (a, b)) in now.chunks_exact(3).zip(then.chunks_exact(3)).enumerate() {
                let (x, y) = (x0 + (k % bw) as u32, y0 + (k / bw) as u32);
                if !m.get(x, y) {
                    continue;
                }
                total += 1;
                if !changed(a, b, limit) {
                    same += 1;
                    kept.set(x, y, true);
                }
            }
            if total == 0 {
                continue;
            }
            let share = same as f64 / total as f64;
            if share >= p.min_unchanged as f64 && best.as_ref().is_none_or(|b| share > b.0) {
                best = Some((share, kept, r));
            }
        }
        let Some((share, mut kept, r)) = best else {
            continue;
        };
        keep_main_pieces(&mut kept, cell, 0.5);
        let Some(bbox) = kept.bbox() else { continue };
        if by_frame.get(&g.frame).is_some_and(|bs| {
            bs.iter()
                .any(|&(i, b)| Some(i) != g.replace && b.iou(&bbox) as f64 > exclusive_iou)
        }) {
            continue;
        }
        match g.replace {
            None => {
                let it = &items[r];
                added.push(DatasetItem {
                    frame: g.frame,
                    label: g.label,
                    bbox,
                    mask: kept.to_coco(),
                    support: it.support,
                    score: it.score * share as f32,
                });
            }
            // Only a gain: the unchanged part of the reference must reach past the item.
            Some(i) if bbox.area() > items[i].bbox.area() => {
                let it = &items[i];
                restored.push((
                    i,
                    DatasetItem {
                        bbox,
                        mask: kept.to_coco(),
                        ..it.clone()
                    },
                ));
            }
            Some(_) => {}
        }
    }
    st.held = added.len();
    st.restored = restored.len();
    for (i, it) in restored {
        items[i] = it;
    }
    if let Some(stats) = stats {
        for a in added.iter().chain(anchors.iter().map(|&i| &items[i])) {
            if let Some(s) = stats.iter_mut().find(|s| s.label == a.label) {
                s.items += 1;
                s.held += 1;
            }
        }
    }
    items.extend(added);
    items.sort_by_key(|i| (i.frame, i.label));
    st.ms = t0.elapsed().as_secs_f64() * 1e3;
    Ok(st)
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Rgb;

    const W: u32 = 64;
    const H: u32 = 48;
    /// The object: a 16×12 red rectangle at (20, 16).
    const OBJ: [f32; 4] = [20.0, 16.0, 36.0, 28.0];

    fn frame(object: bool, cover_from_x: Option<u32>) -> RgbImage {
        RgbImage::from_fn(W, H, |x, y| {
            let inside = (20..36).contains(&x) && (16..28).contains(&y);
            if cover_from_x.is_some_and(|c| x >= c && (10..40).contains(&y)) {
                Rgb([230, 180, 150])
            } else if inside && object {
                Rgb([200, 30, 30])
            } else {
                Rgb([90, 90, 90 + (x % 7) as u8])
            }
        })
    }

    fn item(frame: u32, b: [f32; 4]) -> DatasetItem {
        let bbox = BBox::new(b[0], b[1], b[2], b[3]);
        DatasetItem {
            frame,
            label: 0,
            bbox,
            mask: Mask::from_box(W, H, &bbox).to_coco(),
            support: 4,
            score: 1.0,
        }
    }

    /// The frames `need` of `frames`, as a video reader yields them.
    fn stream(
        frames: &[RgbImage],
        need: &BTreeSet<u32>,
    ) -> impl Iterator<Item = Result<(u32, RgbImage)>> + use<> {
        let v: Vec<Result<(u32, RgbImage)>> = frames
            .iter()
            .enumerate()
            .filter(|(i, _)| need.contains(&(*i as u32)))
            .map(|(i, f)| Ok((i as u32, f.clone())))
            .collect();
        v.into_iter()
    }

    fn run(items: &mut Vec<DatasetItem>, frames: &[RgbImage]) -> HoldStats {
        run_with(items, frames, &HoldParams::default())
    }

    fn run_with(items: &mut Vec<DatasetItem>, frames: &[RgbImage], p: &HoldParams) -> HoldStats {
        let mut stats = vec![ObjectFrameStats {
            label: 0,
            items: items.len() as u32,
            ..Default::default()
        }];
        let st = hold_from_frames(
            items,
            Some(&mut stats),
            frames.len() as u32,
            (W, H),
            0.02,
            0.7,
            |need| Ok(stream(frames, need)),
            p,
        )
        .unwrap();
        assert_eq!(stats[0].held as usize, st.held);
        st
    }

    #[test]
    fn a_still_object_is_kept_while_in_view_and_not_once_covered_or_taken() {
        // Frames 0–4: items. 5, 6: in view, no item. 7: covered from x = 24 on (a third of
        // the object still shows). 8: covered entirely. 9: taken away.
        let mut frames: Vec<RgbImage> = (0..7).map(|_| frame(true, None)).collect();
        frames.push(frame(true, Some(25)));
        frames.push(frame(true, Some(0)));
        frames.push(frame(false, None));
        let mut items: Vec<DatasetItem> = (0..5).map(|f| item(f, OBJ)).collect();
        let st = run(&mut items, &frames);
        assert_eq!(st.candidates, 5);
        let held: Vec<u32> = items
            .iter()
            .filter(|i| i.frame >= 5)
            .map(|i| i.frame)
            .collect();
        assert_eq!(held, vec![5, 6]);
        for it in items.iter().filter(|i| i.frame >= 5) {
            assert_eq!(it.bbox, BBox::new(20.0, 16.0, 36.0, 28.0));
            assert!((it.score - 1.0).abs() < 1e-6);
        }
    }

    #[test]
    fn a_partly_covered_object_keeps_the_part_in_view() {
        // The hand covers x ≥ 30 of a 16-px-wide object: 10 of 16 columns stay, above half.
        let mut frames: Vec<RgbImage> = (0..5).map(|_| frame(true, None)).collect();
        frames.push(frame(true, Some(30)));
        let mut items: Vec<DatasetItem> = (0..5).map(|f| item(f, OBJ)).collect();
        run(&mut items, &frames);
        let it = items.iter().find(|i| i.frame == 5).expect("frame 5 held");
        assert_eq!(it.bbox, BBox::new(20.0, 16.0, 30.0, 28.0));
        assert!((it.score - 10.0 / 16.0).abs() < 1e-3, "score {}", it.score);
    }

    #[test]
    fn a_gap_before_the_first_items_is_filled_backwards_and_a_moving_object_is_not_held() {
        let frames: Vec<RgbImage> = (0..8).map(|_| frame(true, None)).collect();
        // Still from frame 3 on: frames 0–2 are held from frame 3.
        let mut items: Vec<DatasetItem> = (3..8).map(|f| item(f, OBJ)).collect();
        run(&mut items, &frames);
        assert_eq!(
            items.iter().map(|i| i.frame).collect::<Vec<_>>(),
            (0..8).collect::<Vec<_>>()
        );
        // Items that move by 4 px a frame are never still: no reference, nothing held.
        let mut moving: Vec<DatasetItem> = (3..8)
            .map(|f| {
                let dx = 4.0 * f as f32;
                item(f, [OBJ[0] - 12.0 + dx, OBJ[1], OBJ[2] - 12.0 + dx, OBJ[3]])
            })
            .collect();
        let st = run(&mut moving, &frames);
        assert_eq!((st.candidates, st.held, moving.len()), (0, 0, 5));
    }

    #[test]
    fn a_shrunk_item_of_a_still_object_is_restored_unless_its_pixels_changed() {
        // Frames 0–4: whole items. 5–7: the object lies still but its items are its left
        // quarter (box area 0.25 of the whole). In frame 7 a hand covers it (x ≥ 20).
        let mut frames: Vec<RgbImage> = (0..7).map(|_| frame(true, None)).collect();
        frames.push(frame(true, Some(20)));
        let part = [OBJ[0], OBJ[1], OBJ[0] + 4.0, OBJ[3]];
        let shrinking = || -> Vec<DatasetItem> {
            (0..5)
                .map(|f| item(f, OBJ))
                .chain((5..8).map(|f| item(f, part)))
                .collect()
        };
        let mut items = shrinking();
        let st = run(&mut items, &frames);
        assert_eq!((st.shrunk, st.restored, st.held), (3, 2, 0));
        let boxes: Vec<BBox> = items
            .iter()
            .filter(|i| i.frame >= 5)
            .map(|i| i.bbox)
            .collect();
        let whole = BBox::new(OBJ[0], OBJ[1], OBJ[2], OBJ[3]);
        assert_eq!(
            boxes,
            vec![whole, whole, BBox::new(part[0], part[1], part[2], part[3])]
        );
        // Off: nothing changes.
        let mut items = shrinking();
        let before = items.clone();
        let st = run_with(
            &mut items,
            &frames,
            &HoldParams {
                max_shrink: 0.0,
                ..Default::default()
            },
        );
        assert_eq!((st.shrunk, st.restored), (0, 0));
        assert_eq!(items, before);
    }

    #[test]
    fn a_partial_parameter_file_keeps_the_other_defaults() {
        let p: HoldParams = serde_json::from_str(r#"{"lift_margin": 2.0}"#).unwrap();
        assert_eq!(p.lift_margin, 2.0);
        assert_eq!(p.max_shrink, HoldParams::default().max_shrink);
        assert_eq!(p.max_shrink, 0.8);
    }

    #[test]
    fn another_object_in_the_same_place_blocks_the_hold_and_bad_params_are_named() {
        let frames: Vec<RgbImage> = (0..6).map(|_| frame(true, None)).collect();
        let mut items: Vec<DatasetItem> = (0..5).map(|f| item(f, OBJ)).collect();
        let mut other = item(5, OBJ);
        other.label = 1;
        items.push(other);
        let st = run(&mut items, &frames);
        assert_eq!(st.held, 0);
        let bad = HoldParams {
            max_diff: 1.5,
            ..Default::default()
        };
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains("max_diff"), "{e}");
    }
    #[test]
    fn the_place_an_object_was_lifted_from_anchors_the_frames_before_its_first_item() {
        // 128×96: the object rests at (20, 16) in frames 0–6 and is carried off to the right
        // from frame 7 (x ≥ 60). Its items start at frame 6, half of it, already in the hand.
        let (w, h) = (128u32, 96u32);
        let draw = |at: Option<u32>| {
            RgbImage::from_fn(w, h, |x, y| match at {
                Some(ox) if (ox..ox + 16).contains(&x) && (16..28).contains(&y) => {
                    Rgb([200, 30, 30])
                }
                _ => Rgb([90, 90, 90 + (x % 7) as u8]),
            })
        };
        let frames: Vec<RgbImage> = (0..14u32)
            .map(|f| draw(Some(if f <= 6 { 20 } else { 60 + 4 * (f - 7) })))
            .collect();
        let mk = |f: u32, b: [f32; 4]| {
            let bbox = BBox::new(b[0], b[1], b[2], b[3]);
            DatasetItem {
                frame: f,
                label: 0,
                bbox,
                mask: Mask::from_box(w, h, &bbox).to_coco(),
                support: 3,
                score: 0.9,
            }
        };
        let first: Vec<DatasetItem> = std::iter::once(mk(6, [28.0, 16.0, 36.0, 28.0]))
            .chain((7..14u32).map(|f| {
                let x = 60.0 + 4.0 * (f - 7) as f32;
                mk(f, [x, 16.0, x + 16.0, 28.0])
            }))
            .collect();
        let go = |p: &HoldParams| {
            let mut items = first.clone();
            let st = hold_from_frames(
                &mut items,
                None,
                14,
                (w, h),
                0.02,
                0.7,
                |need| Ok(stream(&frames, need)),
                p,
            )
            .unwrap();
            (items, st)
        };
        let (items, st) = go(&HoldParams::default());
        assert_eq!(st.lift_footprints, 1);
        let before: Vec<(u32, BBox)> = items
            .iter()
            .filter(|i| i.frame < 6)
            .map(|i| (i.frame, i.bbox))
            .collect();
        assert_eq!(before.len(), 6, "{before:?}");
        for (f, b) in before {
            assert_eq!(b, BBox::new(20.0, 16.0, 36.0, 28.0), "frame {f}");
        }
        // A region no larger than the first item cuts the footprint: nothing is anchored.
        let (items, st) = go(&HoldParams {
            lift_margin: 0.0,
            ..Default::default()
        });
        assert_eq!((st.lift_footprints, items.len()), (0, first.len()));
    }
}
