//! Binary masks: bit-packed in memory, run-length encoded (COCO RLE) on disk.

use anyhow::{Context, Result, bail, ensure};
use image::GrayImage;
use serde::{Deserialize, Serialize};

use super::BBox;

/// A binary mask, row-major, one bit per pixel packed into `u64` words.
///
/// Bit-packing makes IoU and the ≥ 50 % mask vote popcounts over words, and keeps thousands of
/// per-frame track masks in memory (640×480 = 38 KiB each).
#[derive(Clone, PartialEq, Eq)]
pub struct Mask {
    width: u32,
    height: u32,
    words: Vec<u64>,
}

impl std::fmt::Debug for Mask {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "Mask({}x{}, area {})",
            self.width,
            self.height,
            self.area()
        )
    }
}

impl Mask {
    pub fn new(width: u32, height: u32) -> Self {
        let n = (width as usize * height as usize).div_ceil(64);
        Self {
            width,
            height,
            words: vec![0; n],
        }
    }

    pub fn from_fn(width: u32, height: u32, mut f: impl FnMut(u32, u32) -> bool) -> Self {
        let mut m = Self::new(width, height);
        for y in 0..height {
            for x in 0..width {
                if f(x, y) {
                    m.set(x, y, true);
                }
            }
        }
        m
    }

    /// Pixels strictly above `threshold` are set.
    pub fn from_gray(img: &GrayImage, threshold: u8) -> Self {
        let (w, h) = img.dimensions();
        let mut m = Self::new(w, h);
        for (i, p) in img.as_raw().iter().enumerate() {
            if *p > threshold {
                m.words[i / 64] |= 1 << (i % 64);
            }
        }
        m
    }

    /// 0/255 grey image, the DAVIS annotation convention.
    pub fn to_gray(&self) -> GrayImage {
        let mut raw = vec![0u8; self.len()];
        for (i, v) in raw.iter_mut().enumerate() {
            if self.get_index(i) {
                *v = 255;
            }
        }
        GrayImage::from_raw(self.width, self.height, raw).expect("buffer has w*h bytes")
    }

    /// A filled rectangle, clipped to the mask; pixel centres inside the box are set.
    pub fn from_box(width: u32, height: u32, b: &BBox) -> Self {
        let mut m = Self::new(width, height);
        let x0 = (b.x0 - 0.5).ceil().max(0.0) as u32;
        let y0 = (b.y0 - 0.5).ceil().max(0.0) as u32;
        let x1 = ((b.x1 - 0.5).ceil().max(0.0) as u32).min(width);
        let y1 = ((b.y1 - 0.5).ceil().max(0.0) as u32).min(height);
        for y in y0..y1 {
            for x in x0..x1 {
                m.set(x, y, true);
            }
        }
        m
    }

    pub fn width(&self) -> u32 {
        self.width
    }

    pub fn height(&self) -> u32 {
        self.height
    }

    pub fn len(&self) -> usize {
        self.width as usize * self.height as usize
    }

    pub fn is_empty(&self) -> bool {
        self.words.iter().all(|w| *w == 0)
    }

    #[inline]
    pub fn get(&self, x: u32, y: u32) -> bool {
        self.get_index(y as usize * self.width as usize + x as usize)
    }

    #[inline]
    pub fn get_index(&self, i: usize) -> bool {
        self.words[i / 64] >> (i % 64) & 1 == 1
    }

    #[inline]
    pub fn set(&mut self, x: u32, y: u32, v: bool) {
        let i = y as usize * self.width as usize + x as usize;
        if v {
            self.words[i / 64] |= 1 << (i % 64);
        } else {
            self.words[i / 64] &= !(1 << (i % 64));
        }
    }

    /// The packed bits: pixel `i = y * width + x` is bit `i % 64` of word `i / 64`, and bits
    /// past `width * height` are zero. For word-parallel measures outside this module (DAVIS F).
    pub fn words(&self) -> &[u64] {
        &self.words
    }

    /// From packed bits in the layout of [`Mask::words`]; bits past `width * height` are cleared.
    pub fn from_words(width: u32, height: u32, mut words: Vec<u64>) -> Result<Mask> {
        let len = width as usize * height as usize;
        ensure!(
            words.len() == len.div_ceil(64),
            "{} words for a {width}x{height} mask, expected {}",
            words.len(),
            len.div_ceil(64)
        );
        if !len.is_multiple_of(64)
            && let Some(last) = words.last_mut()
        {
            *last &= (1u64 << (len % 64)) - 1;
        }
        Ok(Mask {
            width,
            height,
            words,
        })
    }

    pub fn area(&self) -> u64 {
        self.words.iter().map(|w| w.count_ones() as u64).sum()
    }

    fn check_same_size(&self, other: &Mask) -> Result<()> {
        ensure!(
            self.width == other.width && self.height == other.height,
            "mask sizes differ: {}x{} vs {}x{}",
            self.width,
            self.height,
            other.width,
            other.height
        );
        Ok(())
    }

    pub fn intersection_area(&self, other: &Mask) -> Result<u64> {
        self.check_same_size(other)?;
        Ok(self
            .words
            .iter()
            .zip(&other.words)
            .map(|(a, b)| (a & b).count_ones() as u64)
            .sum())
    }

    /// Region IoU (the DAVIS J measure for one frame). Two empty masks have IoU 1, as in DAVIS.
    pub fn iou(&self, other: &Mask) -> Result<f64> {
        self.check_same_size(other)?;
        let (mut inter, mut union) = (0u64, 0u64);
        for (a, b) in self.words.iter().zip(&other.words) {
            inter += (a & b).count_ones() as u64;
            union += (a | b).count_ones() as u64;
        }
        Ok(if union == 0 {
            1.0
        } else {
            inter as f64 / union as f64
        })
    }

    pub fn and(&self, other: &Mask) -> Result<Mask> {
        self.check_same_size(other)?;
        Ok(self.zip_words(other, |a, b| a & b))
    }

    pub fn or(&self, other: &Mask) -> Result<Mask> {
        self.check_same_size(other)?;
        Ok(self.zip_words(other, |a, b| a | b))
    }

    /// Pixels of `self` not in `other`.
    pub fn and_not(&self, other: &Mask) -> Result<Mask> {
        self.check_same_size(other)?;
        Ok(self.zip_words(other, |a, b| a & !b))
    }

    fn zip_words(&self, other: &Mask, f: impl Fn(u64, u64) -> u64) -> Mask {
        Mask {
            width: self.width,
            height: self.height,
            words: self
                .words
                .iter()
                .zip(&other.words)
                .map(|(a, b)| f(*a, *b))
                .collect(),
        }
    }

    /// Clears pixel `i` (row-major index).
    pub fn clear_index(&mut self, i: usize) {
        self.words[i / 64] &= !(1 << (i % 64));
    }

    /// Pixels set in at least `min_votes` of `masks` (the SODC ≥ 50 % merge).
    pub fn vote(masks: &[&Mask], min_votes: usize) -> Result<Mask> {
        let first = masks.first().context("vote over zero masks")?;
        let mut out = Mask::new(first.width, first.height);
        for m in masks {
            first.check_same_size(m)?;
        }
        let mut counts = [0u16; 64];
        for wi in 0..first.words.len() {
            if masks.iter().all(|m| m.words[wi] == 0) {
                continue;
            }
            counts.iter_mut().for_each(|c| *c = 0);
            for m in masks {
                let mut w = m.words[wi];
                while w != 0 {
                    let b = w.trailing_zeros() as usize;
                    counts[b] += 1;
                    w &= w - 1;
                }
            }
            let mut word = 0u64;
            for (b, c) in counts.iter().enumerate() {
                if *c as usize >= min_votes {
                    word |= 1 << b;
                }
            }
            out.words[wi] = word;
        }
        Ok(out)
    }

    /// Tight bounding box of the set pixels in continuous coordinates, `None` when empty.
    pub fn bbox(&self) -> Option<BBox> {
        let w = self.width as usize;
        let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0usize, 0usize);
        for (wi, word) in self.words.iter().enumerate() {
            let mut bits = *word;
            while bits != 0 {
                let i = wi * 64 + bits.trailing_zeros() as usize;
                bits &= bits - 1;
                let (x, y) = (i % w, i / w);
                x0 = x0.min(x);
                x1 = x1.max(x);
                y0 = y0.min(y);
                y1 = y1.max(y);
            }
        }
        (x0 != usize::MAX)
            .then(|| BBox::new(x0 as f32, y0 as f32, (x1 + 1) as f32, (y1 + 1) as f32))
    }

    /// Shift by whole pixels; what leaves the frame is lost.
    pub fn translate(&self, dx: i32, dy: i32) -> Mask {
        let (w, h) = (self.width as i64, self.height as i64);
        let mut out = Mask::new(self.width, self.height);
        for (wi, word) in self.words.iter().enumerate() {
            let mut bits = *word;
            while bits != 0 {
                let i = (wi * 64 + bits.trailing_zeros() as usize) as i64;
                bits &= bits - 1;
                let (x, y) = (i % w + dx as i64, i / w + dy as i64);
                if (0..w).contains(&x) && (0..h).contains(&y) {
                    let j = (y * w + x) as usize;
                    out.words[j / 64] |= 1 << (j % 64);
                }
            }
        }
        out
    }

    /// Nearest-neighbour resize (pixel-centre sampling).
    pub fn resize(&self, width: u32, height: u32) -> Mask {
        let sx = self.width as f64 / width as f64;
        let sy = self.height as f64 / height as f64;
        let mut out = Mask::new(width, height);
        for y in 0..height {
            let src_y = (((y as f64 + 0.5) * sy) as u32).min(self.height.saturating_sub(1));
            for x in 0..width {
                let src_x = (((x as f64 + 0.5) * sx) as u32).min(self.width.saturating_sub(1));
                if self.get(src_x, src_y) {
                    out.set(x, y, true);
                }
            }
        }
        out
    }

    /// COCO run-length encoding (column-major, first run counts zeros).
    ///
    /// Only the bounding box is scanned: pixels outside it extend the surrounding zero runs, so
    /// encoding costs O(box area), not O(frame).
    pub fn to_rle(&self) -> Rle {
        let (w, h) = (self.width as usize, self.height as usize);
        let mut runs = RunBuilder::default();
        match self.bbox() {
            None => runs.push(false, (w * h) as u64),
            Some(b) => {
                let (x0, x1) = (b.x0 as usize, b.x1 as usize);
                let (y0, y1) = (b.y0 as usize, b.y1 as usize);
                runs.push(false, (x0 * h) as u64);
                for x in x0..x1 {
                    runs.push(false, y0 as u64);
                    for y in y0..y1 {
                        runs.push(self.get_index(y * w + x), 1);
                    }
                    runs.push(false, (h - y1) as u64);
                }
                runs.push(false, ((w - x1) * h) as u64);
            }
        }
        Rle {
            height: self.height,
            width: self.width,
            counts: runs.finish(),
        }
    }

    pub fn from_rle(rle: &Rle) -> Result<Mask> {
        let (w, h) = (rle.width as usize, rle.height as usize);
        let total: u64 = rle.counts.iter().map(|c| *c as u64).sum();
        ensure!(
            total == (w * h) as u64,
            "RLE counts sum to {total}, expected {w}x{h} = {}",
            w * h
        );
        let mut m = Mask::new(rle.width, rle.height);
        let mut pos = 0usize;
        for (k, c) in rle.counts.iter().enumerate() {
            let c = *c as usize;
            if k % 2 == 1 {
                for p in pos..pos + c {
                    let (x, y) = (p / h, p % h);
                    m.words[(y * w + x) / 64] |= 1 << ((y * w + x) % 64);
                }
            }
            pos += c;
        }
        Ok(m)
    }
}

/// Accumulates pixels into COCO runs (alternating, starting with zeros).
#[derive(Default)]
struct RunBuilder {
    counts: Vec<u32>,
    cur: bool,
    run: u64,
}

impl RunBuilder {
    fn push(&mut self, v: bool, n: u64) {
        if n == 0 {
            return;
        }
        if v != self.cur {
            self.counts.push(self.run as u32);
            self.run = 0;
            self.cur = v;
        }
        self.run += n;
    }

    fn finish(mut self) -> Vec<u32> {
        self.counts.push(self.run as u32);
        self.counts
    }
}

/// Uncompressed COCO RLE: column-major run lengths starting with a run of zeros.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Rle {
    pub height: u32,
    pub width: u32,
    pub counts: Vec<u32>,
}

/// COCO `segmentation` object `{"size": [h, w], "counts": ...}`; `counts` is either the compressed
/// string of pycocotools' `rleToString` or a plain list of run lengths. Writers emit the string.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CocoRle {
    pub size: [u32; 2],
    pub counts: RleCounts,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum RleCounts {
    Compressed(String),
    Raw(Vec<u32>),
}

impl Rle {
    /// pycocotools' compact string form (`maskApi.c: rleToString`).
    pub fn to_coco_string(&self) -> String {
        let mut s = String::new();
        for i in 0..self.counts.len() {
            let mut x = self.counts[i] as i64;
            if i > 2 {
                x -= self.counts[i - 2] as i64;
            }
            loop {
                let mut c = (x & 0x1f) as u8;
                x >>= 5;
                let more = if c & 0x10 != 0 { x != -1 } else { x != 0 };
                if more {
                    c |= 0x20;
                }
                s.push((c + 48) as char);
                if !more {
                    break;
                }
            }
        }
        s
    }

    /// Inverse of [`Rle::to_coco_string`] (`maskApi.c: rleFrString`).
    pub fn from_coco_string(height: u32, width: u32, s: &str) -> Result<Rle> {
        let bytes = s.as_bytes();
        let mut counts: Vec<u32> = Vec::new();
        let mut p = 0usize;
        while p < bytes.len() {
            let mut x: i64 = 0;
            let mut k = 0u32;
            loop {
                let Some(&b) = bytes.get(p) else {
                    bail!("RLE string ends inside a run at byte {p}");
                };
                if !(48..48 + 64).contains(&b) {
                    bail!("RLE string has invalid byte {b:#04x} at {p}");
                }
                if k >= 12 {
                    bail!("RLE string run too long at byte {p}");
                }
                let c = (b - 48) as i64;
                x |= (c & 0x1f) << (5 * k);
                p += 1;
                k += 1;
                if c & 0x20 == 0 {
                    if c & 0x10 != 0 {
                        x |= -1i64 << (5 * k);
                    }
                    break;
                }
            }
            if counts.len() > 2 {
                x += counts[counts.len() - 2] as i64;
            }
            if !(0..=u32::MAX as i64).contains(&x) {
                bail!("RLE string decodes to an invalid run length {x}");
            }
            counts.push(x as u32);
        }
        Ok(Rle {
            height,
            width,
            counts,
        })
    }

    pub fn to_coco(&self) -> CocoRle {
        CocoRle {
            size: [self.height, self.width],
            counts: RleCounts::Compressed(self.to_coco_string()),
        }
    }

    pub fn from_coco(c: &CocoRle) -> Result<Rle> {
        let [h, w] = c.size;
        Ok(match &c.counts {
            RleCounts::Compressed(s) => Rle::from_coco_string(h, w, s)?,
            RleCounts::Raw(v) => Rle {
                height: h,
                width: w,
                counts: v.clone(),
            },
        })
    }

    /// Area without decoding: the sum of the odd runs.
    pub fn area(&self) -> u64 {
        self.counts
            .iter()
            .skip(1)
            .step_by(2)
            .map(|c| *c as u64)
            .sum()
    }
}

impl Mask {
    pub fn to_coco(&self) -> CocoRle {
        self.to_rle().to_coco()
    }

    pub fn from_coco(c: &CocoRle) -> Result<Mask> {
        Mask::from_rle(&Rle::from_coco(c)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn random_mask(rng: &mut impl Rng, w: u32, h: u32) -> Mask {
        // Blobs rather than salt-and-pepper so runs of all lengths appear.
        let cx = rng.random_range(0..w) as f32;
        let cy = rng.random_range(0..h) as f32;
        let r = rng.random_range(1.0..=(w.min(h) as f32));
        Mask::from_fn(w, h, |x, y| {
            let d = ((x as f32 - cx).powi(2) + (y as f32 - cy).powi(2)).sqrt();
            d < r || (x * 7 + y * 3) % 11 == 0
        })
    }

    #[test]
    fn rle_round_trips_through_string_and_counts() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for _ in 0..50 {
            let w = rng.random_range(1..90);
            let h = rng.random_range(1..70);
            let m = random_mask(&mut rng, w, h);
            let rle = m.to_rle();
            assert_eq!(rle.area(), m.area());
            let s = rle.to_coco_string();
            let back = Rle::from_coco_string(h, w, &s).unwrap();
            assert_eq!(back, rle);
            assert_eq!(Mask::from_rle(&back).unwrap(), m);
        }
    }

    #[test]
    fn rle_matches_pycocotools_known_string() {
        // pycocotools.mask.encode(np.asfortranarray(m)) for a 4x3 mask with pixels (row 1, col 0),
        // (row 2, col 0), (row 0, col 2) gives counts [1, 2, 5, 1, 3] and the string "125ON".
        // Column-major scan: col0 = [0,1,1,0], col1 = [0,0,0,0], col2 = [1,0,0,0].
        let mut m = Mask::new(3, 4);
        m.set(0, 1, true);
        m.set(0, 2, true);
        m.set(2, 0, true);
        let rle = m.to_rle();
        assert_eq!(rle.counts, vec![1, 2, 5, 1, 3]);
        // Runs after the third are stored as deltas: 1-2 = -1 -> 'O', 3-5 = -2 -> 'N'.
        assert_eq!(rle.to_coco_string(), "125ON");
        // Edge cases of the box-limited scan: full, empty, corners, a box touching the bottom.
        assert_eq!(
            Mask::from_fn(3, 4, |_, _| true).to_rle().counts,
            vec![0, 12]
        );
        assert_eq!(Mask::new(3, 4).to_rle().counts, vec![12]);
        let corners = Mask::from_fn(3, 4, |x, y| (x, y) == (0, 0) || (x, y) == (2, 3));
        assert_eq!(corners.to_rle().counts, vec![0, 1, 10, 1]);
        let bottom = Mask::from_fn(3, 4, |x, y| x >= 1 && y >= 2);
        assert_eq!(bottom.to_rle().counts, vec![6, 2, 2, 2]);
    }

    #[test]
    fn bbox_iou_vote() {
        let a = Mask::from_box(20, 10, &BBox::new(2.0, 1.0, 6.0, 4.0));
        assert_eq!(a.area(), 12);
        assert_eq!(a.bbox(), Some(BBox::new(2.0, 1.0, 6.0, 4.0)));
        let b = Mask::from_box(20, 10, &BBox::new(4.0, 1.0, 8.0, 4.0));
        assert!((a.iou(&b).unwrap() - 6.0 / 18.0).abs() < 1e-12);
        let c = Mask::from_box(20, 10, &BBox::new(5.0, 1.0, 9.0, 4.0));
        let v = Mask::vote(&[&a, &b, &c], 2).unwrap();
        assert_eq!(v.bbox(), Some(BBox::new(4.0, 1.0, 8.0, 4.0)));
        assert!(Mask::new(5, 5).bbox().is_none());
        assert!(a.iou(&Mask::new(3, 3)).is_err());
    }

    #[test]
    fn bad_rle_is_an_error_not_a_panic() {
        assert!(Rle::from_coco_string(2, 2, "\u{7f}").is_err());
        assert!(Rle::from_coco_string(2, 2, "o").is_err());
        assert_eq!(Rle::from_coco_string(2, 2, "4").unwrap().counts, vec![4]);
        let bad = Rle {
            height: 2,
            width: 2,
            counts: vec![1, 1],
        };
        assert!(Mask::from_rle(&bad).is_err());
    }

    #[test]
    fn gray_round_trip_and_resize() {
        let m = Mask::from_fn(31, 17, |x, y| (x + y) % 3 == 0);
        assert_eq!(Mask::from_gray(&m.to_gray(), 127), m);
        let big = Mask::from_box(40, 40, &BBox::new(10.0, 10.0, 30.0, 30.0));
        let moved = big.translate(15, -12);
        assert_eq!(moved.bbox(), Some(BBox::new(25.0, 0.0, 40.0, 18.0)));
        assert_eq!(moved.area(), 15 * 18);
        let small = big.resize(20, 20);
        assert_eq!(small.bbox(), Some(BBox::new(5.0, 5.0, 15.0, 15.0)));
    }
}
