//! COCO-format training datasets: loading (through [`crate::coco`]), frame images (files or
//! `video.mp4#NNNNN` frames of a video, as `showtell synth` writes them), and the
//! time-contiguous train/val split.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};
use image::RgbImage;
use serde::{Deserialize, Serialize};

use crate::coco::{CocoGt, CocoImage};
use crate::primitives::{BBox, Mask};

/// A detector class: the dataset's category, in category-id order (= first-grasp order).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ClassInfo {
    /// COCO category id, reported back in detections.
    pub id: i64,
    pub name: String,
}

/// Where a COCO image's pixels are: an image file, or frame `index` (display order) of a video.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ImageRef {
    File(PathBuf),
    VideoFrame { video: PathBuf, index: usize },
}

impl ImageRef {
    /// `file_name` relative to `root`; `name.mp4#00012` (also `.mov`, `.m4v`) is a video frame.
    pub fn parse(root: &Path, file_name: &str) -> Result<Self> {
        if let Some((video, frame)) = file_name.rsplit_once('#') {
            let is_video = Path::new(video)
                .extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "mp4" | "mov" | "m4v"));
            if is_video {
                let index = frame.parse::<usize>().with_context(|| {
                    format!("file_name {file_name:?}: frame number after `#` is not an integer")
                })?;
                return Ok(Self::VideoFrame {
                    video: root.join(video),
                    index,
                });
            }
        }
        Ok(Self::File(root.join(file_name)))
    }

    pub fn display(&self) -> String {
        match self {
            Self::File(p) => p.display().to_string(),
            Self::VideoFrame { video, index } => format!("{}#{index:05}", video.display()),
        }
    }
}

/// Decode the images `refs` point at, in the given order; each video is opened and decoded once.
pub fn load_images(refs: &[ImageRef]) -> Result<Vec<RgbImage>> {
    let mut out: Vec<Option<RgbImage>> = (0..refs.len()).map(|_| None).collect();
    let mut wanted: BTreeMap<&Path, HashMap<usize, Vec<usize>>> = BTreeMap::new();
    for (k, r) in refs.iter().enumerate() {
        match r {
            ImageRef::File(p) => {
                out[k] = Some(
                    image::open(p)
                        .with_context(|| format!("reading image {}", p.display()))?
                        .to_rgb8(),
                );
            }
            ImageRef::VideoFrame { video, index } => wanted
                .entry(video.as_path())
                .or_default()
                .entry(*index)
                .or_default()
                .push(k),
        }
    }
    for (video, frames) in wanted {
        let last = frames.keys().copied().max().unwrap_or(0);
        let src = crate::video::open(video, &crate::video::SourceOptions::default())
            .with_context(|| format!("opening video {}", video.display()))?;
        for f in src {
            let f = f.with_context(|| format!("decoding {}", video.display()))?;
            if let Some(ks) = frames.get(&f.index) {
                for &k in ks {
                    out[k] = Some(f.image.clone());
                }
            }
            if f.index >= last {
                break;
            }
        }
    }
    out.into_iter()
        .zip(refs)
        .map(|(img, r)| {
            img.with_context(|| format!("{}: frame not found in the video", r.display()))
        })
        .collect()
}

/// One training image with its boxes; `labels[i]` indexes [`Dataset::classes`].
#[derive(Clone, Debug)]
pub struct Item {
    pub image_id: i64,
    pub image: ImageRef,
    pub width: u32,
    pub height: u32,
    /// Position in time (the `frame_index`, else the order of image ids).
    pub frame_index: usize,
    pub boxes: Vec<BBox>,
    pub labels: Vec<usize>,
    /// `masks[i]`: box `i`'s object mask where the annotation has an RLE segmentation
    /// (ground truth and SODC datasets do); augmentation uses it to keep warped boxes tight.
    pub masks: Vec<Option<BoxMask>>,
}

/// An object mask cropped to its box: full-frame masks would cost 38 KiB each at 640×480,
/// for every object of every training frame.
#[derive(Clone, Debug, PartialEq)]
pub struct BoxMask {
    pub x0: u32,
    pub y0: u32,
    pub mask: Mask,
}

impl BoxMask {
    /// The part of `full` inside `b` (grown to whole pixels); `None` when nothing is set there.
    pub fn crop(full: &Mask, b: &BBox) -> Option<Self> {
        let (x0, y0) = (b.x0.floor().max(0.0) as u32, b.y0.floor().max(0.0) as u32);
        let x1 = (b.x1.ceil().max(0.0) as u32).min(full.width());
        let y1 = (b.y1.ceil().max(0.0) as u32).min(full.height());
        if x1 <= x0 || y1 <= y0 {
            return None;
        }
        let mask = Mask::from_fn(x1 - x0, y1 - y0, |x, y| full.get(x0 + x, y0 + y));
        (mask.area() > 0).then_some(Self { x0, y0, mask })
    }

    /// The mask on a frame resized by (`sx`, `sy`) (nearest source pixel under each centre).
    pub fn scaled(&self, sx: f32, sy: f32) -> Option<Self> {
        let (w, h) = (self.mask.width() as f32, self.mask.height() as f32);
        let (x0, y0) = ((self.x0 as f32 * sx).floor(), (self.y0 as f32 * sy).floor());
        let (x1, y1) = (
            ((self.x0 as f32 + w) * sx).ceil(),
            ((self.y0 as f32 + h) * sy).ceil(),
        );
        let (nw, nh) = ((x1 - x0).max(1.0) as u32, (y1 - y0).max(1.0) as u32);
        let mask = Mask::from_fn(nw, nh, |x, y| {
            let u = ((x0 + x as f32 + 0.5) / sx).floor() as i64;
            let v = ((y0 + y as f32 + 0.5) / sy).floor() as i64;
            self.get(u, v)
        });
        (mask.area() > 0).then_some(Self {
            x0: x0 as u32,
            y0: y0 as u32,
            mask,
        })
    }

    /// Whether frame pixel (`x`, `y`) is set; anything outside the crop is not.
    pub fn get(&self, x: i64, y: i64) -> bool {
        let (u, v) = (x - self.x0 as i64, y - self.y0 as i64);
        u >= 0
            && v >= 0
            && u < self.mask.width() as i64
            && v < self.mask.height() as i64
            && self.mask.get(u as u32, v as u32)
    }
}

impl Item {
    /// The item on its image resized to `width × height`: boxes and masks follow.
    pub fn resized(&self, width: u32, height: u32) -> Item {
        let (sx, sy) = (
            width as f32 / self.width as f32,
            height as f32 / self.height as f32,
        );
        Item {
            image_id: self.image_id,
            image: self.image.clone(),
            width,
            height,
            frame_index: self.frame_index,
            boxes: self.boxes.iter().map(|b| b.scale(sx, sy)).collect(),
            labels: self.labels.clone(),
            masks: self
                .masks
                .iter()
                .map(|m| m.as_ref().and_then(|m| m.scaled(sx, sy)))
                .collect(),
        }
    }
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
    /// The ground truth as loaded (validation is scored against it with [`crate::eval`]).
    pub gt: CocoGt,
    /// The last `negatives` items are negatives ([`Dataset::add_negatives`]): training only,
    /// never validation, which stays the demonstration's own held-out frames.
    pub negatives: usize,
    pub negative_sources: Vec<NegativeSource>,
}

/// Frames that show none of the dataset's objects, added by [`Dataset::add_negatives`]; every
/// region of them is background in training. Recorded in the model.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct NegativeSource {
    /// As given: a video, a folder of JPEG/PNG images, or a COCO dataset without annotations.
    pub path: String,
    /// SHA-256 of the video or of the COCO annotation file; for a folder, of the list of its
    /// images' names and SHA-256s.
    pub sha256: String,
    /// Frames taken (every `every`-th of the source's).
    pub frames: usize,
    pub every: usize,
}

/// Annotation file names looked for inside a dataset directory, in order.
pub const ANNOTATION_FILES: [&str; 3] = ["annotations.json", "coco_gt.json", "coco.json"];

/// Boxes smaller than this (px, either side, after clipping) are dropped: no anchor can match
/// them and their regression targets would be extreme.
pub const MIN_BOX_SIDE: f32 = 1.0;

/// Whether `path` names a COCO dataset: a JSON file, or a directory holding one of
/// [`ANNOTATION_FILES`].
pub fn is_coco(path: &Path) -> bool {
    let json = path
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("json"));
    path.is_file() && json || path.is_dir() && annotation_file(path).is_ok()
}

/// The annotation file of a dataset directory (or `path` itself when it is a file).
pub fn annotation_file(path: &Path) -> Result<PathBuf> {
    if !path.is_dir() {
        return Ok(path.to_path_buf());
    }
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
        })
}

fn image_size(at: &str, i: usize, im: &CocoImage) -> Result<(u32, u32)> {
    match (im.width, im.height) {
        (Some(w), Some(h)) if w > 0 && h > 0 => Ok((w, h)),
        (w, h) => bail!(
            "{at}: images[{i}] (id {}): width and height must be positive, got {w:?}×{h:?}",
            im.id
        ),
    }
}

impl Dataset {
    /// Load from a directory holding one of [`ANNOTATION_FILES`] (or from the JSON file itself);
    /// image paths are relative to the annotation file's directory.
    pub fn load(path: &Path) -> Result<Self> {
        let ann = annotation_file(path)?;
        let root = ann
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_else(|| PathBuf::from("."));
        let gt = CocoGt::load(&ann)?;
        let sha = crate::util::sha256_file(&ann)?;
        Self::from_coco(gt, &root, &ann, sha)
    }

    fn from_coco(gt: CocoGt, root: &Path, ann: &Path, sha: String) -> Result<Self> {
        let at = ann.display().to_string();
        ensure!(!gt.images.is_empty(), "{at}: `images` is empty");
        ensure!(!gt.categories.is_empty(), "{at}: `categories` is empty");
        let mut cats = gt.categories.clone();
        cats.sort_by_key(|c| c.id);
        let class_of: HashMap<i64, usize> =
            cats.iter().enumerate().map(|(k, c)| (c.id, k)).collect();
        let classes: Vec<ClassInfo> = cats
            .iter()
            .map(|c| ClassInfo {
                id: c.id,
                name: c.name.clone(),
            })
            .collect();
        let mut by_id: HashMap<i64, usize> = HashMap::new();
        let mut items = Vec::with_capacity(gt.images.len());
        let mut names = HashMap::new();
        for (i, im) in gt.images.iter().enumerate() {
            let (width, height) = image_size(&at, i, im)?;
            let name = im
                .file_name
                .as_deref()
                .with_context(|| format!("{at}: images[{i}] (id {}) has no `file_name`", im.id))?;
            if let Some(j) = names.insert(name.to_string(), i) {
                bail!("{at}: images[{i}]: file_name {name} also used by images[{j}]");
            }
            by_id.insert(im.id, i);
            items.push(Item {
                image_id: im.id,
                image: ImageRef::parse(root, name).with_context(|| format!("{at}: images[{i}]"))?,
                width,
                height,
                frame_index: im.frame_index.unwrap_or(usize::MAX),
                boxes: Vec::new(),
                labels: Vec::new(),
                masks: Vec::new(),
            });
        }
        // `CocoGt::validate` has checked that every annotation names a listed image and
        // category and has a finite, non-negative box.
        for (j, a) in gt.annotations.iter().enumerate() {
            let (Some(&i), Some(&k)) = (by_id.get(&a.image_id), class_of.get(&a.category_id))
            else {
                bail!("{at}: annotations[{j}] refers to an unknown image or category");
            };
            if a.iscrowd != 0 {
                continue;
            }
            let it = &mut items[i];
            let b = a.bbox().clamp(it.width as f32, it.height as f32);
            if b.width() < MIN_BOX_SIDE || b.height() < MIN_BOX_SIDE {
                tracing::debug!(
                    "{at}: annotations[{j}]: box {:?} too small after clipping, skipped",
                    a.bbox
                );
                continue;
            }
            let mask = match a.rle() {
                Some(rle) => {
                    let full = Mask::from_coco(&rle)
                        .with_context(|| format!("{at}: annotations[{j}].segmentation"))?;
                    ensure!(
                        full.width() == it.width && full.height() == it.height,
                        "{at}: annotations[{j}].segmentation is {}×{} but image {} is {}×{}",
                        full.width(),
                        full.height(),
                        a.image_id,
                        it.width,
                        it.height
                    );
                    BoxMask::crop(&full, &b)
                }
                // Polygons (or no segmentation): the box alone.
                None => None,
            };
            it.boxes.push(b);
            it.labels.push(k);
            it.masks.push(mask);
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
            gt,
            negatives: 0,
            negative_sources: Vec::new(),
        })
    }

    /// Append every `every`-th frame of `path` as a negative: a view of the place the detector
    /// will work in, with none of the objects. A demonstration shows one table; without
    /// negatives, nothing tells the detector that other tables, mugs, boxes or other
    /// assemblies of the same kit are background. `path` is a video, a folder of JPEG/PNG
    /// images, or a COCO dataset (directory or JSON) whose images have no annotations (what
    /// `showtell synth --workspace-of` writes). Returns the number of frames added.
    pub fn add_negatives(&mut self, path: &Path, every: usize) -> Result<usize> {
        ensure!(every > 0, "--negatives-every must be at least 1");
        let at = path.display().to_string();
        ensure!(path.exists(), "negatives {at}: not found");
        // (image, width, height) of every source frame, in order.
        let (frames, sha256): (Vec<(ImageRef, u32, u32)>, String) = if is_coco(path) {
            let ann = annotation_file(path)?;
            let gt = CocoGt::load(&ann).with_context(|| format!("negatives {at}"))?;
            ensure!(
                gt.annotations.is_empty(),
                "negatives {}: has {} annotations, but negatives must show none of the objects",
                ann.display(),
                gt.annotations.len()
            );
            let root = ann.parent().unwrap_or(Path::new("."));
            let mut images = gt.images.clone();
            images.sort_by_key(|im| (im.frame_index.unwrap_or(usize::MAX), im.id));
            let ann_at = ann.display().to_string();
            let mut v = Vec::with_capacity(images.len());
            for (i, im) in images.iter().enumerate() {
                let (w, h) = image_size(&ann_at, i, im)?;
                let name = im.file_name.as_deref().with_context(|| {
                    format!("{ann_at}: images[{i}] (id {}) has no `file_name`", im.id)
                })?;
                v.push((ImageRef::parse(root, name)?, w, h));
            }
            (v, crate::util::sha256_file(&ann)?)
        } else if path.is_dir() {
            // Frames as `showtell video` and the seeders read a folder: natural order, one size.
            let folder = match crate::video::FolderSource::open(path, &Default::default()) {
                Ok(f) => f,
                Err(crate::video::VideoError::NoFrames { .. }) => bail!(
                    "negatives {at}: no frames (expected a video, a folder of JPEG/PNG images, \
                     or a COCO dataset)"
                ),
                Err(e) => return Err(e).with_context(|| format!("negatives {at}")),
            };
            let info = crate::video::VideoSource::info(&folder);
            let (w, h) = (info.width, info.height);
            let files = folder.files();
            let v = files
                .iter()
                .map(|f| (ImageRef::File(f.clone()), w, h))
                .collect();
            (v, crate::util::frames_sha256(files)?)
        } else {
            let src = crate::video::open(path, &crate::video::SourceOptions::default())
                .with_context(|| format!("negatives {at}: opening it as a video"))?;
            let info = src.info();
            let (w, h) = (info.output_width, info.output_height);
            let v = info
                .selected
                .iter()
                .map(|&index| {
                    let video = path.to_path_buf();
                    (ImageRef::VideoFrame { video, index }, w, h)
                })
                .collect();
            (v, crate::util::sha256_file(path)?)
        };
        let taken: Vec<_> = frames.into_iter().step_by(every).collect();
        ensure!(
            !taken.is_empty(),
            "negatives {at}: no frames (expected a video, a folder of JPEG/PNG images, or a \
             COCO dataset)"
        );
        // Ids and times after the dataset's own, so neither collides with an annotated image.
        let id0 = self.items.iter().map(|it| it.image_id).max().unwrap_or(0) + 1;
        let t0 = self.items.last().map_or(0, |it| it.frame_index + 1);
        let added = taken.len();
        for (k, (image, width, height)) in taken.into_iter().enumerate() {
            self.items.push(Item {
                image_id: id0 + k as i64,
                image,
                width,
                height,
                frame_index: t0 + k,
                boxes: Vec::new(),
                labels: Vec::new(),
                masks: Vec::new(),
            });
        }
        self.negatives += added;
        self.negative_sources.push(NegativeSource {
            path: at,
            sha256,
            frames: added,
            every,
        });
        Ok(added)
    }

    /// Parse from JSON text (for tests and in-memory datasets).
    pub fn from_json_str(json: &str, root: &Path) -> Result<Self> {
        let gt: CocoGt = serde_json::from_str(json).context("parsing COCO JSON")?;
        gt.validate().context("invalid COCO ground truth")?;
        let ann = root.join("annotations.json");
        Self::from_coco(gt, root, &ann, crate::util::sha256_bytes(json.as_bytes()))
    }

    /// [`time_split`] of the dataset's own frames, with every negative in the training part:
    /// validation scores the demonstration's held-out frames only.
    pub fn split(&self, val_fraction: f32, segments: usize) -> Split {
        let n = self.items.len();
        let own = n - self.negatives.min(n);
        let mut split = time_split(own, val_fraction, segments);
        split.train.extend(own..n);
        split
    }

    /// Decode every item's image (in item order), checking sizes against the annotation.
    pub fn load_images(&self) -> Result<Vec<RgbImage>> {
        let refs: Vec<ImageRef> = self.items.iter().map(|it| it.image.clone()).collect();
        let images = load_images(&refs)?;
        for (img, item) in images.iter().zip(&self.items) {
            ensure!(
                img.width() == item.width && img.height() == item.height,
                "{} is {}×{} but {} says {}×{}",
                item.image.display(),
                img.width(),
                img.height(),
                self.annotations_path.display(),
                item.width,
                item.height
            );
        }
        Ok(images)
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
            "annotations":[{"id":1,"image_id":1,"category_id":0,"bbox":[1,1,5,5],"area":25}],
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

    #[test]
    fn resized_items_carry_boxes_and_masks() {
        let b = BBox::new(20.0, 10.0, 60.0, 50.0);
        let full = Mask::from_box(100, 80, &b);
        let item = Item {
            image_id: 1,
            image: ImageRef::File(PathBuf::from("a.png")),
            width: 100,
            height: 80,
            frame_index: 0,
            boxes: vec![b],
            labels: vec![0],
            masks: vec![BoxMask::crop(&full, &b)],
        };
        let r = item.resized(75, 60);
        assert_eq!(r.boxes, vec![BBox::new(15.0, 7.5, 45.0, 37.5)]);
        let m = r.masks[0].as_ref().unwrap();
        // 30 × 30 px, give or take the half pixel each edge rounds to.
        let area = m.mask.area();
        assert!((28 * 28..=31 * 31).contains(&area), "area {area}");
        assert!(m.get(30, 20) && !m.get(10, 20) && !m.get(30, 45));
    }

    /// A folder of frames and a COCO set without annotations come in as negatives after the
    /// dataset's own frames, with fresh ids, in training only; a COCO set that annotates
    /// anything, an empty folder and a missing path are refused by name.
    #[test]
    fn negatives_train_only_and_bad_sources_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let frames = dir.path().join("ws");
        std::fs::create_dir_all(&frames).unwrap();
        for k in 0..5u8 {
            RgbImage::from_pixel(12, 10, image::Rgb([k, 0, 0]))
                .save(frames.join(format!("{k:02}.png")))
                .unwrap();
        }
        std::fs::write(frames.join("notes.txt"), "not a frame").unwrap();
        let own: Vec<String> = (0..20)
            .map(|i| {
                format!(
                    r#"{{"id":{},"file_name":"f{i}.png","width":12,"height":10}}"#,
                    100 + i
                )
            })
            .collect();
        let json = format!(
            r#"{{"images":[{}],"annotations":[{{"id":1,"image_id":100,"category_id":0,"bbox":[1,1,5,5],"area":25}}],
            "categories":[{{"id":0,"name":"object_0"}}]}}"#,
            own.join(",")
        );
        let mut d = Dataset::from_json_str(&json, dir.path()).unwrap();
        assert_eq!(d.split(0.25, 2), time_split(20, 0.25, 2));
        assert_eq!(d.add_negatives(&frames, 2).unwrap(), 3);
        assert_eq!(d.items.len(), 23);
        assert_eq!(d.negatives, 3);
        let ids: Vec<i64> = d.items[20..].iter().map(|it| it.image_id).collect();
        assert_eq!(ids, vec![120, 121, 122]);
        assert!(
            d.items[20..]
                .iter()
                .all(|it| it.boxes.is_empty() && it.width == 12)
        );
        assert_eq!(
            d.items[21].image,
            ImageRef::File(frames.join("02.png")),
            "every second frame, in name order"
        );
        let s = d.split(0.25, 2);
        assert_eq!(s.val, time_split(20, 0.25, 2).val);
        assert_eq!(&s.train[s.train.len() - 3..], &[20, 21, 22]);
        assert_eq!(d.negative_sources[0].frames, 3);
        assert_eq!(d.negative_sources[0].sha256.len(), 64);
        let refs: Vec<ImageRef> = d.items[20..].iter().map(|it| it.image.clone()).collect();
        assert_eq!(load_images(&refs).unwrap()[2].get_pixel(0, 0).0, [4, 0, 0]);

        // A COCO set: images without annotations are negatives, any annotation is refused.
        let coco = dir.path().join("ws.json");
        let empty = r#"{"images":[{"id":0,"file_name":"ws/00.png","width":12,"height":10}],
            "annotations":[],"categories":[{"id":0,"name":"object_0"}]}"#;
        std::fs::write(&coco, empty).unwrap();
        assert_eq!(d.add_negatives(&coco, 1).unwrap(), 1);
        assert_eq!(d.negatives, 4);
        assert_eq!(d.items[23].image, ImageRef::File(frames.join("00.png")));
        std::fs::write(&coco, &json).unwrap();
        let e = format!("{:#}", d.add_negatives(&coco, 1).unwrap_err());
        assert!(e.contains("ws.json") && e.contains("1 annotations"), "{e}");
        let e = format!(
            "{:#}",
            d.add_negatives(&dir.path().join("nope"), 1).unwrap_err()
        );
        assert!(e.contains("nope") && e.contains("not found"), "{e}");
        let bare = dir.path().join("bare");
        std::fs::create_dir_all(&bare).unwrap();
        let e = format!("{:#}", d.add_negatives(&bare, 1).unwrap_err());
        assert!(e.contains("bare") && e.contains("no frames"), "{e}");
        let e = format!("{:#}", d.add_negatives(&frames, 0).unwrap_err());
        assert!(e.contains("at least 1"), "{e}");
        assert_eq!(d.items.len(), 24, "failed calls add nothing");
    }

    #[test]
    fn video_frame_names_parse() {
        let root = Path::new("/d");
        assert_eq!(
            ImageRef::parse(root, "scene_000/video.mp4#00012").unwrap(),
            ImageRef::VideoFrame {
                video: PathBuf::from("/d/scene_000/video.mp4"),
                index: 12
            }
        );
        assert_eq!(
            ImageRef::parse(root, "frames/00001.png").unwrap(),
            ImageRef::File(PathBuf::from("/d/frames/00001.png"))
        );
        let e = format!("{:#}", ImageRef::parse(root, "v.mp4#x1").unwrap_err());
        assert!(e.contains("v.mp4#x1"), "{e}");
    }
}
