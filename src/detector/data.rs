//! COCO-format training datasets: loading, validation and the time-contiguous train/val split.
//!
//! Own serde types for the subset of COCO the detector reads (plus the optional `frame_index`
//! that showtell's datasets carry), so that a malformed file fails here with the file, the entry
//! and the field named, rather than deep inside training.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};
use serde::{Deserialize, Serialize};

use crate::primitives::BBox;

#[derive(Clone, Debug, Deserialize)]
pub struct CocoFile {
    pub images: Vec<CocoImage>,
    #[serde(default)]
    pub annotations: Vec<CocoAnnotation>,
    pub categories: Vec<CocoCategory>,
}

#[derive(Clone, Debug, Deserialize)]
pub struct CocoImage {
    pub id: u64,
    pub file_name: String,
    pub width: u32,
    pub height: u32,
    #[serde(default)]
    pub frame_index: Option<usize>,
    #[serde(default)]
    pub timestamp: Option<f64>,
}

#[derive(Clone, Debug, Deserialize)]
pub struct CocoAnnotation {
    #[serde(default)]
    pub id: Option<u64>,
    pub image_id: u64,
    pub category_id: u64,
    /// `[x, y, w, h]` in pixels.
    pub bbox: [f64; 4],
    #[serde(default)]
    pub iscrowd: u8,
}

#[derive(Clone, Debug, Deserialize)]
pub struct CocoCategory {
    pub id: u64,
    pub name: String,
}

/// A detector class: the dataset's category, in category-id order (= first-grasp order).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ClassInfo {
    /// COCO category id, reported back in detections.
    pub id: u64,
    pub name: String,
}

/// One training image with its boxes; `labels[i]` indexes [`Dataset::classes`].
#[derive(Clone, Debug)]
pub struct Item {
    pub image_id: u64,
    pub path: PathBuf,
    pub width: u32,
    pub height: u32,
    /// Position in time (the `frame_index`, else the order of image ids).
    pub frame_index: usize,
    pub boxes: Vec<BBox>,
    pub labels: Vec<usize>,
}

#[derive(Clone, Debug)]
pub struct Dataset {
    pub root: PathBuf,
    pub annotations_path: PathBuf,
    /// SHA-256 of the annotation file, recorded in the model.
    pub annotations_sha256: String,
    pub classes: Vec<ClassInfo>,
    /// Items in time order.
    pub items: Vec<Item>,
}

/// Annotation file names looked for inside a dataset directory, in order.
pub const ANNOTATION_FILES: [&str; 3] = ["annotations.json", "coco_gt.json", "coco.json"];

/// Boxes smaller than this (px, either side, after clipping) are dropped: no anchor can match
/// them and their regression targets would be extreme.
pub const MIN_BOX_SIDE: f32 = 1.0;

impl Dataset {
    /// Load from a directory holding one of [`ANNOTATION_FILES`] (or from the JSON file itself);
    /// image paths are relative to the annotation file's directory.
    pub fn load(path: &Path) -> Result<Self> {
        let ann = if path.is_dir() {
            ANNOTATION_FILES
                .iter()
                .map(|f| path.join(f))
                .find(|p| p.is_file())
                .with_context(|| {
                    format!(
                        "dataset {}: no annotation file (looked for {})",
                        path.display(),
                        ANNOTATION_FILES.join(", ")
                    )
                })?
        } else {
            path.to_path_buf()
        };
        let root = ann
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_else(|| PathBuf::from("."));
        let coco: CocoFile = crate::util::read_json(&ann)?;
        let sha = crate::util::sha256_file(&ann)?;
        Self::from_coco(coco, &root, &ann, sha)
    }

    fn from_coco(coco: CocoFile, root: &Path, ann: &Path, sha: String) -> Result<Self> {
        let at = ann.display();
        ensure!(!coco.images.is_empty(), "{at}: `images` is empty");
        ensure!(!coco.categories.is_empty(), "{at}: `categories` is empty");
        let mut cats = coco.categories.clone();
        cats.sort_by_key(|c| c.id);
        let mut class_of = HashMap::new();
        for (k, c) in cats.iter().enumerate() {
            if class_of.insert(c.id, k).is_some() {
                bail!("{at}: category id {} appears twice in `categories`", c.id);
            }
        }
        let classes: Vec<ClassInfo> = cats
            .iter()
            .map(|c| ClassInfo {
                id: c.id,
                name: c.name.clone(),
            })
            .collect();
        let mut by_id: BTreeMap<u64, usize> = BTreeMap::new();
        let mut items = Vec::with_capacity(coco.images.len());
        let mut names = HashSet::new();
        for (i, im) in coco.images.iter().enumerate() {
            ensure!(
                im.width > 0 && im.height > 0,
                "{at}: images[{i}] (id {}) has size {}×{}",
                im.id,
                im.width,
                im.height
            );
            ensure!(
                by_id.insert(im.id, i).is_none(),
                "{at}: image id {} appears twice in `images`",
                im.id
            );
            ensure!(
                names.insert(im.file_name.clone()),
                "{at}: file_name {} appears twice in `images`",
                im.file_name
            );
            items.push(Item {
                image_id: im.id,
                path: root.join(&im.file_name),
                width: im.width,
                height: im.height,
                frame_index: im.frame_index.unwrap_or(usize::MAX),
                boxes: Vec::new(),
                labels: Vec::new(),
            });
        }
        for (j, a) in coco.annotations.iter().enumerate() {
            let what = || format!("{at}: annotations[{j}] (id {:?})", a.id);
            let &i = by_id.get(&a.image_id).with_context(|| {
                format!("{}: image_id {} is not in `images`", what(), a.image_id)
            })?;
            let &k = class_of.get(&a.category_id).with_context(|| {
                format!(
                    "{}: category_id {} is not in `categories`",
                    what(),
                    a.category_id
                )
            })?;
            let [x, y, w, h] = a.bbox;
            ensure!(
                [x, y, w, h].iter().all(|v| v.is_finite()) && w >= 0.0 && h >= 0.0,
                "{}: bbox {:?} is not a finite [x, y, w, h] with w, h ≥ 0",
                what(),
                a.bbox
            );
            if a.iscrowd != 0 {
                continue;
            }
            let it = &mut items[i];
            let b = BBox::from_xywh(x as f32, y as f32, w as f32, h as f32)
                .clamp(it.width as f32, it.height as f32);
            if b.width() < MIN_BOX_SIDE || b.height() < MIN_BOX_SIDE {
                tracing::debug!(
                    "{}: box {:?} too small after clipping, skipped",
                    what(),
                    a.bbox
                );
                continue;
            }
            it.boxes.push(b);
            it.labels.push(k);
        }
        // Time order: frame_index where every image has one, else image id.
        if items.iter().all(|it| it.frame_index != usize::MAX) {
            items.sort_by_key(|it| (it.frame_index, it.image_id));
        } else {
            items.sort_by_key(|it| it.image_id);
            for (t, it) in items.iter_mut().enumerate() {
                it.frame_index = t;
            }
        }
        Ok(Self {
            root: root.to_path_buf(),
            annotations_path: ann.to_path_buf(),
            annotations_sha256: sha,
            classes,
            items,
        })
    }

    /// Parse from JSON text (for tests and in-memory datasets).
    pub fn from_json_str(json: &str, root: &Path) -> Result<Self> {
        let coco: CocoFile = serde_json::from_str(json).context("parsing COCO JSON")?;
        let ann = root.join("annotations.json");
        Self::from_coco(coco, root, &ann, crate::util::sha256_bytes(json.as_bytes()))
    }

    /// Load an item's image as RGB8, checking its size against the annotation.
    pub fn load_image(&self, item: &Item) -> Result<image::RgbImage> {
        let img = image::open(&item.path)
            .with_context(|| format!("reading image {}", item.path.display()))?
            .to_rgb8();
        ensure!(
            img.width() == item.width && img.height() == item.height,
            "{} is {}×{} but {} says {}×{}",
            item.path.display(),
            img.width(),
            img.height(),
            self.annotations_path.display(),
            item.width,
            item.height
        );
        Ok(img)
    }
}

/// Indices (into time-ordered items) of the train and validation parts.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Split {
    pub train: Vec<usize>,
    pub val: Vec<usize>,
}

/// Time-contiguous split: the sequence is cut into `segments` equal blocks and the last
/// `val_fraction` of each block is validation. Neighbouring video frames are near-duplicates, so
/// a random split would measure memorisation; several blocks keep every phase of the
/// demonstration (each object handled) represented on both sides.
pub fn time_split(n: usize, val_fraction: f32, segments: usize) -> Split {
    let segments = segments.clamp(1, n.max(1));
    let mut split = Split {
        train: Vec::new(),
        val: Vec::new(),
    };
    for s in 0..segments {
        let (a, b) = (s * n / segments, (s + 1) * n / segments);
        let len = b - a;
        let nv = ((len as f32 * val_fraction).round() as usize).min(len.saturating_sub(1));
        split.train.extend(a..b - nv);
        split.val.extend(b - nv..b);
    }
    split
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_is_contiguous_and_complete() {
        let s = time_split(100, 0.15, 5);
        assert_eq!(s.train.len() + s.val.len(), 100);
        assert_eq!(s.val.len(), 15);
        assert_eq!(&s.val[..3], &[17, 18, 19]);
        assert!(s.train.contains(&16) && s.train.contains(&20));
        let tiny = time_split(3, 0.5, 5);
        assert_eq!(tiny.train.len() + tiny.val.len(), 3);
        assert!(!tiny.train.is_empty());
    }

    #[test]
    fn malformed_datasets_fail_with_the_field() {
        let root = Path::new("/tmp");
        let ok = r#"{"images":[{"id":1,"file_name":"a.png","width":10,"height":10}],
            "annotations":[{"image_id":1,"category_id":0,"bbox":[1,1,5,5]}],
            "categories":[{"id":0,"name":"object_0"}]}"#;
        let d = Dataset::from_json_str(ok, root).unwrap();
        assert_eq!(d.items[0].boxes, vec![BBox::new(1.0, 1.0, 6.0, 6.0)]);
        let bad_cat = ok.replace("\"category_id\":0", "\"category_id\":3");
        let e = format!("{:#}", Dataset::from_json_str(&bad_cat, root).unwrap_err());
        assert!(e.contains("category_id 3"), "{e}");
        let bad_img = ok.replace("\"image_id\":1", "\"image_id\":9");
        let e = format!("{:#}", Dataset::from_json_str(&bad_img, root).unwrap_err());
        assert!(e.contains("image_id 9"), "{e}");
        let bad_box = ok.replace("[1,1,5,5]", "[1,1,-5,5]");
        let e = format!("{:#}", Dataset::from_json_str(&bad_box, root).unwrap_err());
        assert!(e.contains("bbox"), "{e}");
        let dup = ok.replace(
            r#""categories":[{"id":0,"name":"object_0"}]"#,
            r#""categories":[{"id":0,"name":"a"},{"id":0,"name":"b"}]"#,
        );
        assert!(Dataset::from_json_str(&dup, root).is_err());
    }
}
