//! The COCO detection format: ground-truth datasets (written by `synth` and `sodc`, read by the
//! detector and `eval`) and result files; serde types, loading and validation.
//!
//! Field semantics follow pycocotools, because parity with it is the point: the GT `area` field
//! (not `w*h`) decides the area range, `iscrowd` is the only source of the ignore flag, and a
//! result's area is `w*h` (what `COCO.loadRes` sets). Values are `f64` because pycocotools
//! computes in Python floats; IoUs that land exactly on a threshold must compare the same way.

use std::collections::HashMap;
use std::fmt;
use std::marker::PhantomData;
use std::path::Path;

use anyhow::{Context, Result, bail, ensure};
use serde::de::{self, Deserializer, SeqAccess, Visitor};
use serde::{Deserialize, Serialize};

use crate::primitives::{BBox, CocoRle, Mask};

/// A COCO ground-truth file (`instances_*.json` layout). Unknown top-level keys (`info`,
/// `licenses`, ...) are ignored.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct CocoGt {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub info: Option<serde_json::Value>,
    #[serde(deserialize_with = "de_images")]
    pub images: Vec<CocoImage>,
    #[serde(deserialize_with = "de_annotations")]
    pub annotations: Vec<CocoAnnotation>,
    #[serde(deserialize_with = "de_categories")]
    pub categories: Vec<CocoCategory>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CocoImage {
    pub id: i64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub file_name: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub width: Option<u32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub height: Option<u32>,
    /// Frame of the source video (showtell extension; pycocotools ignores it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frame_index: Option<usize>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CocoAnnotation {
    pub id: i64,
    pub image_id: i64,
    pub category_id: i64,
    /// `[x, y, w, h]` in pixels.
    pub bbox: [f64; 4],
    /// Object area (the mask area in COCO); selects the small/medium/large range.
    pub area: f64,
    /// Crowd regions are ignored: detections on them are neither TP nor FP. Missing means 0.
    #[serde(default, deserialize_with = "de_flag")]
    pub iscrowd: u8,
    /// Carried through unchanged; bbox evaluation does not read it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub segmentation: Option<serde_json::Value>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CocoCategory {
    pub id: i64,
    #[serde(default)]
    pub name: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub supercategory: Option<String>,
}

/// One entry of a COCO results file. Extra fields (`id`, `segmentation`, ...) are ignored.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CocoDetection {
    pub image_id: i64,
    pub category_id: i64,
    /// `[x, y, w, h]` in pixels.
    pub bbox: [f64; 4],
    pub score: f64,
}

impl CocoAnnotation {
    pub fn bbox(&self) -> BBox {
        xywh_to_bbox(&self.bbox)
    }

    /// The segmentation as an RLE, when it is one (polygons give `None`).
    pub fn rle(&self) -> Option<CocoRle> {
        self.segmentation
            .as_ref()
            .and_then(|v| serde_json::from_value(v.clone()).ok())
    }

    /// An annotation for an object mask: box, area and RLE all from the mask.
    pub fn from_mask(id: i64, image_id: i64, category_id: i64, mask: &Mask) -> Option<Self> {
        let b = mask.bbox()?;
        let [x, y, w, h] = b.to_xywh();
        Some(Self {
            id,
            image_id,
            category_id,
            bbox: [x as f64, y as f64, w as f64, h as f64],
            area: mask.area() as f64,
            iscrowd: 0,
            segmentation: serde_json::to_value(mask.to_coco()).ok(),
        })
    }
}

impl CocoDetection {
    /// A detection from an xyxy box, as the detector produces them.
    pub fn from_bbox(image_id: i64, category_id: i64, b: &BBox, score: f32) -> Self {
        let [x, y, w, h] = b.to_xywh();
        Self {
            image_id,
            category_id,
            bbox: [x as f64, y as f64, w as f64, h as f64],
            score: score as f64,
        }
    }

    pub fn bbox(&self) -> BBox {
        xywh_to_bbox(&self.bbox)
    }
}

fn xywh_to_bbox(b: &[f64; 4]) -> BBox {
    BBox::from_xywh(b[0] as f32, b[1] as f32, b[2] as f32, b[3] as f32)
}

impl CocoGt {
    /// Read and validate a ground-truth file; errors name the file, the element and the field.
    pub fn load(path: &Path) -> Result<CocoGt> {
        let gt: CocoGt = read_json_with(path, |de| CocoGt::deserialize(de))?;
        gt.validate()
            .with_context(|| format!("invalid COCO ground truth {}", path.display()))?;
        Ok(gt)
    }

    /// Checks what the evaluator relies on: unique image and category ids, annotations that
    /// refer to listed images and categories, finite non-negative boxes and areas.
    pub fn validate(&self) -> Result<()> {
        unique_ids(self.images.iter().map(|i| i.id), "images", "image")?;
        unique_ids(
            self.categories.iter().map(|c| c.id),
            "categories",
            "category",
        )?;
        let index = GtIndex::new(self);
        for (i, a) in self.annotations.iter().enumerate() {
            let at = || format!("annotations[{i}] (id {})", a.id);
            ensure!(
                index.image(a.image_id).is_some(),
                "{}: image_id {} is not in `images`",
                at(),
                a.image_id
            );
            ensure!(
                index.category(a.category_id).is_some(),
                "{}: category_id {} is not in `categories`",
                at(),
                a.category_id
            );
            check_xywh(&a.bbox).with_context(at)?;
            ensure!(
                a.area.is_finite() && a.area >= 0.0,
                "{}: area must be a finite number >= 0, got {}",
                at(),
                a.area
            );
            ensure!(
                a.iscrowd <= 1,
                "{}: iscrowd must be 0 or 1, got {}",
                at(),
                a.iscrowd
            );
        }
        Ok(())
    }
}

/// Read and validate a COCO results file (a JSON list of detections) against its ground truth.
pub fn load_results(path: &Path, gt: &CocoGt) -> Result<Vec<CocoDetection>> {
    // Element by element, so that a bad entry is named by its index.
    let dets: Vec<CocoDetection> = read_json_with(path, |de| indexed(de, "results"))?;
    validate_results(gt, &dets)
        .with_context(|| format!("invalid COCO results {}", path.display()))?;
    Ok(dets)
}

/// pycocotools' `loadRes` rejects results on images outside the GT; we also reject unknown
/// categories (pycocotools silently drops them, which hides label-mapping bugs), non-finite or
/// negative boxes and non-finite scores.
pub fn validate_results(gt: &CocoGt, dets: &[CocoDetection]) -> Result<()> {
    let index = GtIndex::new(gt);
    for (i, d) in dets.iter().enumerate() {
        ensure!(
            index.image(d.image_id).is_some(),
            "results[{i}]: image_id {} is not an image of the ground truth",
            d.image_id
        );
        ensure!(
            index.category(d.category_id).is_some(),
            "results[{i}]: category_id {} is not a category of the ground truth",
            d.category_id
        );
        check_xywh(&d.bbox).with_context(|| format!("results[{i}]"))?;
        ensure!(
            d.score.is_finite(),
            "results[{i}]: score must be a finite number, got {}",
            d.score
        );
    }
    Ok(())
}

fn check_xywh(b: &[f64; 4]) -> Result<()> {
    ensure!(
        b.iter().all(|v| v.is_finite()),
        "bbox must be 4 finite numbers [x, y, w, h], got {b:?}"
    );
    ensure!(
        b[2] >= 0.0 && b[3] >= 0.0,
        "bbox width and height must be >= 0, got [x, y, w, h] = {b:?}"
    );
    Ok(())
}

fn unique_ids(ids: impl Iterator<Item = i64>, list: &str, what: &str) -> Result<()> {
    let mut seen: HashMap<i64, usize> = HashMap::new();
    for (i, id) in ids.enumerate() {
        if let Some(first) = seen.insert(id, i) {
            bail!("{list}[{i}]: duplicate {what} id {id} (also at {list}[{first}])");
        }
    }
    Ok(())
}

/// Sorted image and category ids, the evaluation order pycocotools uses
/// (`sorted(getImgIds())`, `sorted(getCatIds())`).
pub(crate) struct GtIndex {
    pub img_ids: Vec<i64>,
    pub cat_ids: Vec<i64>,
    img_pos: HashMap<i64, usize>,
    cat_pos: HashMap<i64, usize>,
}

impl GtIndex {
    pub fn new(gt: &CocoGt) -> GtIndex {
        let mut img_ids: Vec<i64> = gt.images.iter().map(|i| i.id).collect();
        img_ids.sort_unstable();
        img_ids.dedup();
        let mut cat_ids: Vec<i64> = gt.categories.iter().map(|c| c.id).collect();
        cat_ids.sort_unstable();
        cat_ids.dedup();
        let img_pos = img_ids.iter().enumerate().map(|(i, id)| (*id, i)).collect();
        let cat_pos = cat_ids.iter().enumerate().map(|(i, id)| (*id, i)).collect();
        GtIndex {
            img_ids,
            cat_ids,
            img_pos,
            cat_pos,
        }
    }

    pub fn image(&self, id: i64) -> Option<usize> {
        self.img_pos.get(&id).copied()
    }

    pub fn category(&self, id: i64) -> Option<usize> {
        self.cat_pos.get(&id).copied()
    }
}

/// Parse a JSON file, rejecting trailing data; `parse` reads the top-level value.
fn read_json_with<T>(
    path: &Path,
    parse: impl FnOnce(
        &mut serde_json::Deserializer<serde_json::de::SliceRead<'_>>,
    ) -> serde_json::Result<T>,
) -> Result<T> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let mut de = serde_json::Deserializer::from_slice(&bytes);
    let value = parse(&mut de).with_context(|| format!("parsing {}", path.display()))?;
    de.end()
        .with_context(|| format!("trailing data after the JSON value in {}", path.display()))?;
    Ok(value)
}

struct IndexedVisitor<T> {
    what: &'static str,
    _t: PhantomData<T>,
}

impl<'de, T: Deserialize<'de>> Visitor<'de> for IndexedVisitor<T> {
    type Value = Vec<T>;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        write!(f, "a list of {}", self.what)
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> std::result::Result<Vec<T>, A::Error> {
        let mut out = Vec::with_capacity(seq.size_hint().unwrap_or(0));
        loop {
            match seq.next_element::<T>() {
                Ok(Some(v)) => out.push(v),
                Ok(None) => return Ok(out),
                Err(e) => {
                    return Err(de::Error::custom(format_args!(
                        "{}[{}]: {e}",
                        self.what,
                        out.len()
                    )));
                }
            }
        }
    }
}

fn indexed<'de, D: Deserializer<'de>, T: Deserialize<'de>>(
    d: D,
    what: &'static str,
) -> std::result::Result<Vec<T>, D::Error> {
    d.deserialize_seq(IndexedVisitor {
        what,
        _t: PhantomData,
    })
}

fn de_images<'de, D: Deserializer<'de>>(d: D) -> std::result::Result<Vec<CocoImage>, D::Error> {
    indexed(d, "images")
}

fn de_annotations<'de, D: Deserializer<'de>>(
    d: D,
) -> std::result::Result<Vec<CocoAnnotation>, D::Error> {
    indexed(d, "annotations")
}

fn de_categories<'de, D: Deserializer<'de>>(
    d: D,
) -> std::result::Result<Vec<CocoCategory>, D::Error> {
    indexed(d, "categories")
}

/// `iscrowd` appears as 0/1 or as a boolean in the wild.
fn de_flag<'de, D: Deserializer<'de>>(d: D) -> std::result::Result<u8, D::Error> {
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Flag {
        Bool(bool),
        Int(i64),
    }
    match Flag::deserialize(d)? {
        Flag::Bool(b) => Ok(b as u8),
        Flag::Int(i) if i == 0 || i == 1 => Ok(i as u8),
        Flag::Int(i) => Err(de::Error::custom(format_args!(
            "iscrowd must be 0 or 1, got {i}"
        ))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GT: &str = r#"{"images": [{"id": 1}, {"id": 2}],
        "annotations": [{"id": 1, "image_id": 1, "category_id": 3, "bbox": [1, 2, 3, 4], "area": 12}],
        "categories": [{"id": 3, "name": "mug"}]}"#;

    fn write(dir: &Path, name: &str, text: &str) -> std::path::PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    fn err(r: Result<impl std::fmt::Debug>) -> String {
        format!("{:#}", r.unwrap_err())
    }

    #[test]
    fn loads_and_names_bad_entries() {
        let dir = tempfile::tempdir().unwrap();
        let gt_path = write(dir.path(), "gt.json", GT);
        let gt = CocoGt::load(&gt_path).unwrap();
        assert_eq!(gt.annotations[0].iscrowd, 0);
        assert_eq!(gt.annotations[0].bbox(), BBox::new(1.0, 2.0, 4.0, 6.0));

        let ok =
            r#"[{"image_id": 2, "category_id": 3, "bbox": [0, 0, 5, 5], "score": 0.3, "id": 9}]"#;
        assert_eq!(
            load_results(&write(dir.path(), "ok.json", ok), &gt)
                .unwrap()
                .len(),
            1
        );

        let missing = r#"[{"image_id": 1, "category_id": 3, "bbox": [0, 0, 5, 5], "score": 0.3},
                          {"image_id": 1, "category_id": 3, "bbox": [0, 0, 5, 5]}]"#;
        let e = err(load_results(
            &write(dir.path(), "missing.json", missing),
            &gt,
        ));
        assert!(
            e.contains("missing.json") && e.contains("results[1]") && e.contains("score"),
            "{e}"
        );

        let unknown_img =
            r#"[{"image_id": 5, "category_id": 3, "bbox": [0, 0, 5, 5], "score": 0.3}]"#;
        let e = err(load_results(
            &write(dir.path(), "img.json", unknown_img),
            &gt,
        ));
        assert!(e.contains("results[0]") && e.contains("image_id 5"), "{e}");

        let unknown_cat =
            r#"[{"image_id": 1, "category_id": 4, "bbox": [0, 0, 5, 5], "score": 0.3}]"#;
        let e = err(load_results(
            &write(dir.path(), "cat.json", unknown_cat),
            &gt,
        ));
        assert!(e.contains("category_id 4"), "{e}");

        let negative =
            r#"[{"image_id": 1, "category_id": 3, "bbox": [0, 0, -5, 5], "score": 0.3}]"#;
        let e = err(load_results(&write(dir.path(), "neg.json", negative), &gt));
        assert!(
            e.contains("results[0]") && e.contains("width and height"),
            "{e}"
        );

        let short_box = r#"[{"image_id": 1, "category_id": 3, "bbox": [0, 0, 5], "score": 0.3}]"#;
        let e = err(load_results(
            &write(dir.path(), "short.json", short_box),
            &gt,
        ));
        assert!(e.contains("results[0]"), "{e}");
    }

    #[test]
    fn bad_ground_truth_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let no_area = GT.replace(r#", "area": 12"#, "");
        let e = err(CocoGt::load(&write(dir.path(), "a.json", &no_area)));
        assert!(
            e.contains("a.json") && e.contains("annotations[0]") && e.contains("area"),
            "{e}"
        );

        let dup = GT.replace(r#"{"id": 2}"#, r#"{"id": 1}"#);
        let e = err(CocoGt::load(&write(dir.path(), "b.json", &dup)));
        assert!(
            e.contains("images[1]") && e.contains("duplicate image id 1"),
            "{e}"
        );

        let orphan = GT.replace(r#""image_id": 1"#, r#""image_id": 9"#);
        let e = err(CocoGt::load(&write(dir.path(), "c.json", &orphan)));
        assert!(
            e.contains("annotations[0]") && e.contains("image_id 9"),
            "{e}"
        );

        let crowd = GT.replace(r#""area": 12"#, r#""area": 12, "iscrowd": 2"#);
        let e = err(CocoGt::load(&write(dir.path(), "d.json", &crowd)));
        assert!(e.contains("iscrowd"), "{e}");

        let crowd_bool = GT.replace(r#""area": 12"#, r#""area": 12, "iscrowd": true"#);
        let gt = CocoGt::load(&write(dir.path(), "e.json", &crowd_bool)).unwrap();
        assert_eq!(gt.annotations[0].iscrowd, 1);
    }
}
