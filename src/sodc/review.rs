//! `showtell sodc review`: a person fixes what consolidation got wrong — merge two objects,
//! split one in time, drop an object or frames — and the dataset is rewritten.
//!
//! The rewritten dataset replaces the old one atomically (images are hard-linked, not copied),
//! objects are renumbered by first grasp again, and the manifest records every operation.

use std::collections::BTreeMap;
use std::path::Path;
use std::str::FromStr;

use anyhow::{Context, Result, bail, ensure};

use super::assemble::DatasetItem;
use super::dataset::{self, Consolidation, DATASET_FORMAT, Manifest, ObjectEntry};
use crate::coco::CocoGt;
use crate::primitives::{Frame, Mask};
use crate::util::{self, StagedDir};

#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ReviewOp {
    /// Relabel the second object as the first (same frame: masks united).
    Merge(u32, u32),
    /// Remove an object.
    Drop(u32),
    /// Remove items in frames `first..=last`, of one object or of all.
    DropFrames {
        object: Option<u32>,
        first: u32,
        last: u32,
    },
    /// Items of `object` from frame `at` on become a new object.
    Split { object: u32, at: u32 },
}

impl std::fmt::Display for ReviewOp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ReviewOp::Merge(a, b) => write!(f, "merge {a},{b}"),
            ReviewOp::Drop(k) => write!(f, "drop {k}"),
            ReviewOp::DropFrames {
                object: None,
                first,
                last,
            } => write!(f, "drop-frames {first}-{last}"),
            ReviewOp::DropFrames {
                object: Some(k),
                first,
                last,
            } => write!(f, "drop-frames {k}:{first}-{last}"),
            ReviewOp::Split { object, at } => write!(f, "split {object}@{at}"),
        }
    }
}

fn num(s: &str, what: &str) -> Result<u32> {
    s.trim()
        .parse()
        .with_context(|| format!("{what}: expected a non-negative integer, got {s:?}"))
}

/// `A,B` for merge.
pub fn parse_merge(s: &str) -> Result<ReviewOp> {
    let (a, b) = s
        .split_once(',')
        .with_context(|| format!("--merge expects A,B (two object ids), got {s:?}"))?;
    Ok(ReviewOp::Merge(num(a, "--merge")?, num(b, "--merge")?))
}

/// `K@FRAME` for split.
pub fn parse_split(s: &str) -> Result<ReviewOp> {
    let (k, f) = s
        .split_once('@')
        .with_context(|| format!("--split expects OBJECT@FRAME, got {s:?}"))?;
    Ok(ReviewOp::Split {
        object: num(k, "--split")?,
        at: num(f, "--split")?,
    })
}

/// `FIRST-LAST` or `K:FIRST-LAST` for drop-frames.
pub fn parse_drop_frames(s: &str) -> Result<ReviewOp> {
    let (object, range) = match s.split_once(':') {
        Some((k, r)) => (Some(num(k, "--drop-frames")?), r),
        None => (None, s),
    };
    let (a, b) = range.split_once('-').unwrap_or((range, range));
    let (first, last) = (num(a, "--drop-frames")?, num(b, "--drop-frames")?);
    ensure!(
        first <= last,
        "--drop-frames {s:?}: the first frame is after the last"
    );
    Ok(ReviewOp::DropFrames {
        object,
        first,
        last,
    })
}

impl FromStr for ReviewOp {
    type Err = anyhow::Error;

    /// The manifest's own notation, e.g. `merge 0,2`, `split 1@80`.
    fn from_str(s: &str) -> Result<Self> {
        let (verb, arg) = s
            .split_once(' ')
            .with_context(|| format!("review operation {s:?}: expected `<verb> <argument>`"))?;
        match verb {
            "merge" => parse_merge(arg),
            "drop" => Ok(ReviewOp::Drop(num(arg, "drop")?)),
            "drop-frames" => parse_drop_frames(arg),
            "split" => parse_split(arg),
            _ => bail!("unknown review operation {verb:?} (merge, drop, drop-frames, split)"),
        }
    }
}

struct Item {
    frame: u32,
    label: u32,
    mask: Mask,
}

/// Apply `ops` in order to the dataset at `dir` and rewrite it in place.
pub fn review(dir: &Path, ops: &[ReviewOp]) -> Result<Manifest> {
    let mut manifest: Manifest = util::read_json(&dir.join("manifest.json"))?;
    ensure!(
        manifest.format == DATASET_FORMAT,
        "{}: format {:?}, expected {DATASET_FORMAT:?}",
        dir.join("manifest.json").display(),
        manifest.format
    );
    let coco = CocoGt::load(&dir.join("annotations.json"))?;
    let consolidation: Consolidation = util::read_json_gz(&dir.join("consolidation.json.gz"))?;
    let mut items = Vec::new();
    for a in &coco.annotations {
        let rle = a.rle().with_context(|| {
            format!(
                "annotations.json: annotation {} has no RLE segmentation",
                a.id
            )
        })?;
        items.push(Item {
            frame: a.image_id as u32,
            label: (a.category_id - 1) as u32,
            mask: Mask::from_coco(&rle)
                .with_context(|| format!("annotations.json: annotation {}", a.id))?,
        });
    }
    let mut objects: BTreeMap<u32, ObjectEntry> =
        manifest.objects.iter().map(|o| (o.id, o.clone())).collect();
    let clustering = &consolidation.clustering;
    let seeds_of = |o: &ObjectEntry| -> Vec<u32> {
        o.groups
            .iter()
            .filter_map(|g| clustering.objects.get(*g as usize))
            .flat_map(|g| {
                g.units
                    .iter()
                    .map(|&u| clustering.units[u as usize].seed_frame)
            })
            .collect()
    };

    for op in ops {
        let need = |k: u32, objects: &BTreeMap<u32, ObjectEntry>| -> Result<()> {
            ensure!(
                objects.contains_key(&k),
                "{op}: there is no object {k} (objects: {:?})",
                objects.keys().collect::<Vec<_>>()
            );
            Ok(())
        };
        match *op {
            ReviewOp::Merge(a, b) => {
                need(a, &objects)?;
                need(b, &objects)?;
                ensure!(a != b, "{op}: cannot merge an object with itself");
                let ob = objects.remove(&b).context("checked")?;
                let oa = objects.get_mut(&a).context("checked")?;
                oa.first_grasp_frame = oa.first_grasp_frame.min(ob.first_grasp_frame);
                oa.cluster_tracks += ob.cluster_tracks;
                oa.seed_frames += ob.seed_frames;
                oa.groups.extend(ob.groups);
                for it in items.iter_mut().filter(|i| i.label == b) {
                    it.label = a;
                }
                items = unite_same_frame(items)?;
            }
            ReviewOp::Drop(k) => {
                need(k, &objects)?;
                objects.remove(&k);
                items.retain(|i| i.label != k);
            }
            ReviewOp::DropFrames {
                object,
                first,
                last,
            } => {
                if let Some(k) = object {
                    need(k, &objects)?;
                }
                items.retain(|i| {
                    !((first..=last).contains(&i.frame) && object.is_none_or(|k| k == i.label))
                });
            }
            ReviewOp::Split { object, at } => {
                need(object, &objects)?;
                let new = objects.keys().max().copied().unwrap_or(0) + 1;
                let moved = items
                    .iter()
                    .filter(|i| i.label == object && i.frame >= at)
                    .count();
                ensure!(
                    moved > 0,
                    "{op}: object {object} has no items from frame {at} on"
                );
                let old = objects.get(&object).context("checked")?.clone();
                let later_seed = seeds_of(&old).into_iter().filter(|f| *f >= at).min();
                let first_item = items
                    .iter()
                    .filter(|i| i.label == object && i.frame >= at)
                    .map(|i| i.frame)
                    .min()
                    .unwrap_or(at);
                for it in items
                    .iter_mut()
                    .filter(|i| i.label == object && i.frame >= at)
                {
                    it.label = new;
                }
                objects.insert(
                    new,
                    ObjectEntry {
                        id: new,
                        name: String::new(),
                        first_grasp_frame: later_seed.unwrap_or(first_item),
                        cluster_tracks: 0,
                        seed_frames: 0,
                        items: 0,
                        groups: old.groups.clone(),
                    },
                );
            }
        }
    }

    // Renumber by first grasp (ties: previous id), as consolidation does.
    let mut order: Vec<ObjectEntry> = objects.into_values().collect();
    order.sort_by_key(|o| (o.first_grasp_frame, o.id));
    let remap: BTreeMap<u32, u32> = order
        .iter()
        .enumerate()
        .map(|(new, o)| (o.id, new as u32))
        .collect();
    for it in &mut items {
        it.label = remap[&it.label];
    }
    items.sort_by_key(|i| (i.frame, i.label));
    for (new, o) in order.iter_mut().enumerate() {
        o.id = new as u32;
        o.name = format!("object_{new}");
        o.items = items.iter().filter(|i| i.label == new as u32).count();
    }
    let ds_items: Vec<DatasetItem> = items
        .iter()
        .filter_map(|i| {
            Some(DatasetItem {
                frame: i.frame,
                label: i.label,
                bbox: i.mask.bbox()?,
                mask: i.mask.to_coco(),
                support: 0,
                score: 1.0,
            })
        })
        .collect();
    manifest.objects = order;
    manifest.items = ds_items.len();
    for op in ops {
        manifest.review.push(op.to_string());
    }
    manifest.review.push(format!(
        "renumbered (old id -> new id): {}",
        remap
            .iter()
            .map(|(a, b)| format!("{a}->{b}"))
            .collect::<Vec<_>>()
            .join(", ")
    ));

    // Rewrite: a staged copy with hard-linked images, swapped in atomically.
    let staged = StagedDir::new(dir)?;
    let root = staged.path();
    for d in ["images", "review", "review/overlays", "labels"] {
        if dir.join(d).exists() {
            std::fs::create_dir_all(root.join(d))?;
        }
    }
    for f in 0..manifest.num_frames {
        let name = dataset::image_name(f);
        link_or_copy(&dir.join(&name), &root.join(&name))?;
    }
    for name in ["consolidation.json.gz", "review/timeline.png"] {
        link_or_copy(&dir.join(name), &root.join(name))?;
    }
    let coco = dataset::to_coco(
        &ds_items,
        manifest.objects.len() as u32,
        manifest.width,
        manifest.height,
        manifest.num_frames,
    )?;
    util::write_json(&root.join("annotations.json"), &coco)?;
    util::write_json(&root.join("manifest.json"), &manifest)?;
    let frames = (0..manifest.num_frames).map(|f| -> Result<Frame> {
        let path = dir.join(dataset::image_name(f));
        let img = image::open(&path)
            .with_context(|| format!("reading {}", path.display()))?
            .to_rgb8();
        Ok(Frame::new(
            f as usize,
            f as f64 / manifest.fps.max(1e-9),
            img,
        ))
    });
    dataset::write_review(
        root,
        frames,
        &ds_items,
        &manifest,
        clustering,
        root.join("labels").exists(),
        None,
    )?;
    staged.commit()?;
    Ok(manifest)
}

/// Same-frame items of one label (after a merge) become one, their masks united.
fn unite_same_frame(items: Vec<Item>) -> Result<Vec<Item>> {
    let mut by: BTreeMap<(u32, u32), Mask> = BTreeMap::new();
    for it in items {
        match by.remove(&(it.frame, it.label)) {
            Some(m) => {
                by.insert((it.frame, it.label), m.or(&it.mask)?);
            }
            None => {
                by.insert((it.frame, it.label), it.mask);
            }
        }
    }
    Ok(by
        .into_iter()
        .map(|((frame, label), mask)| Item { frame, label, mask })
        .collect())
}

fn link_or_copy(from: &Path, to: &Path) -> Result<()> {
    if std::fs::hard_link(from, to).is_err() {
        std::fs::copy(from, to)
            .with_context(|| format!("copying {} to {}", from.display(), to.display()))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ops_parse_and_print_round_trip() {
        for s in [
            "merge 0,2",
            "drop 3",
            "drop-frames 10-20",
            "drop-frames 1:5-9",
            "split 1@80",
        ] {
            let op: ReviewOp = s.parse().unwrap();
            assert_eq!(op.to_string(), s);
        }
        assert_eq!(
            parse_drop_frames("7").unwrap(),
            ReviewOp::DropFrames {
                object: None,
                first: 7,
                last: 7
            }
        );
        assert!(format!("{:#}", parse_merge("1").unwrap_err()).contains("A,B"));
        assert!(format!("{:#}", parse_split("x@3").unwrap_err()).contains("integer"));
        assert!(parse_drop_frames("9-3").is_err());
        assert!("explode 1".parse::<ReviewOp>().is_err());
    }
}
