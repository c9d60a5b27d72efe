//! SODC step 4: per frame and object, merge the group's masks by vote into one dataset item.

use anyhow::{Context, Result};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::cluster::Clustering;
use super::dbscan::NOISE;
use super::track::TrackSet;
use crate::primitives::{BBox, CocoRle, Mask};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct AssembleParams {
    /// A pixel is kept when at least this fraction of the voting masks hold it (paper: 0.5).
    pub vote_fraction: f64,
    /// An object appears in a frame only when at least this fraction of its cluster tracks agree
    /// on one step-3a cluster there. Below it, most of its trackers are lost or scattered (the
    /// object is occluded or out of view) and a merged box would be a guess.
    pub min_support: f64,
    /// Two objects whose merged boxes overlap more than this in one frame are the same pixels
    /// claimed twice; only the better-supported one is kept, so no region carries two labels.
    pub exclusive_iou: f64,
    /// Merged masks smaller than this many pixels are dropped.
    pub min_area: u64,
}

impl Default for AssembleParams {
    fn default() -> Self {
        Self {
            vote_fraction: 0.5,
            min_support: 0.3,
            exclusive_iou: 0.7,
            min_area: 16,
        }
    }
}

/// One labelled object in one frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DatasetItem {
    pub frame: u32,
    /// Object id, 0 = first grasped.
    pub label: u32,
    pub bbox: BBox,
    pub mask: CocoRle,
    /// Cluster tracks whose masks were merged.
    pub support: u32,
    /// `support` / cluster tracks of the object: how sure the consolidation is.
    pub score: f32,
}

/// Why an object is absent from a frame, counted per object for the review report.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ObjectFrameStats {
    pub label: u32,
    pub items: u32,
    pub low_support: u32,
    pub empty_mask: u32,
    pub lost_to_overlap: u32,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Assembly {
    pub params: AssembleParams,
    pub items: Vec<DatasetItem>,
    pub stats: Vec<ObjectFrameStats>,
}

/// Items of one frame, and per object: [items, low support, empty mask, lost to overlap].
type FrameOutcome = (Vec<DatasetItem>, Vec<[u32; 4]>);

/// Run step 4 over all frames (in parallel).
pub fn assemble(set: &TrackSet, c: &Clustering, params: &AssembleParams) -> Result<Assembly> {
    let (w, h) = (set.video.width, set.video.height);
    // unit index per track, object per unit.
    let mut unit_of_track = vec![u32::MAX; set.tracks.len()];
    for (u, unit) in c.units.iter().enumerate() {
        for &t in &unit.tracks {
            unit_of_track[t as usize] = u as u32;
        }
    }
    let mut object_of_unit = vec![u32::MAX; c.units.len()];
    for o in &c.objects {
        for &u in &o.units {
            object_of_unit[u as usize] = o.id;
        }
    }
    let n_obj = c.objects.len();

    let per_frame: Vec<Result<FrameOutcome>> = (0..c.num_frames)
        .into_par_iter()
        .map(|f| {
            let labels = &c.frame_labels[f as usize];
            let mut stats = vec![[0u32; 4]; n_obj];
            let mut items = Vec::new();
            for o in &c.objects {
                // (unit, track, step-3a label) of this object's boxes in frame f.
                let mut boxes: Vec<(u32, u32, i32)> = labels
                    .iter()
                    .filter_map(|&(t, l)| {
                        let u = unit_of_track[t as usize];
                        (u != u32::MAX && object_of_unit[u as usize] == o.id).then_some((u, t, l))
                    })
                    .collect();
                boxes.sort_unstable();
                // One vote per cluster track: a joined seed has two boxes in its seed frame.
                boxes.dedup_by_key(|b| b.0);
                let Some((consensus, support)) = mode(boxes.iter().map(|b| b.2)) else {
                    stats[o.id as usize][1] += 1;
                    continue;
                };
                let needed = (params.min_support * o.units.len() as f64).ceil().max(1.0) as usize;
                if support < needed {
                    stats[o.id as usize][1] += 1;
                    continue;
                }
                let masks: Vec<Mask> = boxes
                    .iter()
                    .filter(|b| b.2 == consensus)
                    .map(|&(_, t, _)| {
                        let track = &set.tracks[t as usize];
                        let p = track.point_at(f).context("box without a track point")?;
                        p.decode_mask(w, h)
                            .with_context(|| format!("track {} frame {f}", track.id))
                    })
                    .collect::<Result<_>>()?;
                let refs: Vec<&Mask> = masks.iter().collect();
                let min_votes = (params.vote_fraction * refs.len() as f64).ceil().max(1.0) as usize;
                let merged = Mask::vote(&refs, min_votes)?;
                let Some(bbox) = merged.bbox().filter(|_| merged.area() >= params.min_area) else {
                    stats[o.id as usize][2] += 1;
                    continue;
                };
                items.push(DatasetItem {
                    frame: f,
                    label: o.id,
                    bbox,
                    mask: merged.to_coco(),
                    support: support as u32,
                    score: support as f32 / o.units.len() as f32,
                });
            }
            // Exclusivity: best-supported first, drop later items overlapping a kept one.
            items.sort_by(|a, b| b.support.cmp(&a.support).then(a.label.cmp(&b.label)));
            let mut kept: Vec<DatasetItem> = Vec::new();
            for it in items {
                if kept
                    .iter()
                    .any(|k| (k.bbox.iou(&it.bbox) as f64) > params.exclusive_iou)
                {
                    stats[it.label as usize][3] += 1;
                } else {
                    stats[it.label as usize][0] += 1;
                    kept.push(it);
                }
            }
            kept.sort_by_key(|i| i.label);
            Ok((kept, stats))
        })
        .collect();

    let mut items = Vec::new();
    let mut stats: Vec<ObjectFrameStats> = (0..n_obj as u32)
        .map(|label| ObjectFrameStats {
            label,
            ..Default::default()
        })
        .collect();
    for r in per_frame {
        let (it, st) = r?;
        items.extend(it);
        for (o, s) in st.iter().enumerate() {
            stats[o].items += s[0];
            stats[o].low_support += s[1];
            stats[o].empty_mask += s[2];
            stats[o].lost_to_overlap += s[3];
        }
    }
    Ok(Assembly {
        params: params.clone(),
        items,
        stats,
    })
}

/// Most common non-noise label and its count; ties go to the smaller label.
fn mode(labels: impl Iterator<Item = i32>) -> Option<(i32, usize)> {
    let mut v: Vec<i32> = labels.filter(|l| *l != NOISE).collect();
    v.sort_unstable();
    let mut best: Option<(i32, usize)> = None;
    let mut i = 0;
    while i < v.len() {
        let j = v[i..].iter().take_while(|x| **x == v[i]).count();
        if best.is_none_or(|(_, n)| j > n) {
            best = Some((v[i], j));
        }
        i += j;
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mode_prefers_count_then_smaller_label() {
        assert_eq!(mode([3, 1, 3, -1, -1, -1, 1].into_iter()), Some((1, 2)));
        assert_eq!(mode([2, 2, 5].into_iter()), Some((2, 2)));
        assert_eq!(mode([-1, -1].into_iter()), None);
    }
}
