//! DAVIS video-object-segmentation measures: J (region IoU) and F (boundary F-measure), with the
//! official per-sequence statistics (mean, recall, decay).
//!
//! Reproduces the official DAVIS metric code (`db_eval_iou`, `f_measure` with `_seg2bmap` and a
//! `skimage.morphology.disk` dilation, `db_statistics`); checked against the reference CSVs in
//! `../shared/data/davis2016` by `tests/davis_parity.rs`. Boundaries and dilations are computed on
//! row-padded bit rows, 64 pixels per word op.

use std::collections::BTreeMap;
use std::io::BufReader;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};
use serde::Serialize;

use crate::primitives::Mask;

/// Boundary tolerance as a fraction of the image diagonal (DAVIS `bound_th`).
pub const BOUND_TH: f64 = 0.008;

/// Region similarity J: IoU of the masks; two empty masks score 1.
pub fn j_measure(pred: &Mask, gt: &Mask) -> Result<f64> {
    pred.iou(gt)
}

/// Boundary precision (predicted boundary pixels near the GT boundary), recall, and F.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct BoundaryScore {
    pub precision: f64,
    pub recall: f64,
    pub f: f64,
}

/// Boundary accuracy F of `pred` against `gt` (DAVIS `f_measure`, `bound_th = 0.008`).
pub fn f_measure(pred: &Mask, gt: &Mask) -> Result<f64> {
    Ok(boundary_score(pred, gt)?.f)
}

/// DAVIS `f_measure` in full: boundaries by `seg2bmap`, each dilated by a disk of radius
/// `ceil(0.008 · ‖(h, w)‖)`, matched against the other; empty boundaries as the official code.
pub fn boundary_score(pred: &Mask, gt: &Mask) -> Result<BoundaryScore> {
    ensure!(
        pred.width() == gt.width() && pred.height() == gt.height(),
        "mask sizes differ: prediction {}x{}, ground truth {}x{}",
        pred.width(),
        pred.height(),
        gt.width(),
        gt.height()
    );
    let (w, h) = (gt.width() as usize, gt.height() as usize);
    let radius = bound_pix(w, h);
    let fg_b = seg2bmap(&RowBits::from_mask(pred));
    let gt_b = seg2bmap(&RowBits::from_mask(gt));
    let n_fg = fg_b.count();
    let n_gt = gt_b.count();
    let (precision, recall) = match (n_fg, n_gt) {
        (0, 0) => (1.0, 1.0),
        (0, _) => (1.0, 0.0),
        (_, 0) => (0.0, 1.0),
        _ => {
            let fg_match = count_near(&fg_b, &gt_b, radius);
            let gt_match = count_near(&gt_b, &fg_b, radius);
            (fg_match as f64 / n_fg as f64, gt_match as f64 / n_gt as f64)
        }
    };
    let f = if precision + recall == 0.0 {
        0.0
    } else {
        2.0 * precision * recall / (precision + recall)
    };
    Ok(BoundaryScore {
        precision,
        recall,
        f,
    })
}

/// `ceil(bound_th · ‖(h, w)‖)`, the dilation radius in pixels (8 for 854×480).
pub fn bound_pix(w: usize, h: usize) -> usize {
    (BOUND_TH * ((h * h + w * w) as f64).sqrt()).ceil() as usize
}

/// Half-widths of `skimage.morphology.disk(radius)`: row `dy` (from `-radius`) covers
/// `|dx| <= half[dy + radius]`, i.e. `dx² + dy² <= radius²`.
pub fn disk_half_widths(radius: usize) -> Vec<usize> {
    let r2 = (radius * radius) as i64;
    (-(radius as i64)..=radius as i64)
        .map(|dy| {
            let rem = r2 - dy * dy;
            let mut dx = (rem as f64).sqrt() as i64;
            while dx * dx > rem {
                dx -= 1;
            }
            while (dx + 1) * (dx + 1) <= rem {
                dx += 1;
            }
            dx as usize
        })
        .collect()
}

/// A binary image with each row padded to whole `u64` words (bit `x % 64` of word `x / 64`),
/// so that horizontal shifts stay within a row. Padding bits are zero on construction.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RowBits {
    pub width: usize,
    pub height: usize,
    wpr: usize,
    data: Vec<u64>,
}

impl RowBits {
    pub fn new(width: usize, height: usize) -> Self {
        let wpr = width.div_ceil(64);
        Self {
            width,
            height,
            wpr,
            data: vec![0; wpr * height],
        }
    }

    pub fn from_mask(m: &Mask) -> Self {
        let (w, h) = (m.width() as usize, m.height() as usize);
        let mut out = Self::new(w, h);
        let src = m.words();
        let word = |i: usize| src.get(i).copied().unwrap_or(0);
        for y in 0..h {
            for j in 0..out.wpr {
                let s = y * w + 64 * j;
                let (q, r) = (s / 64, s % 64);
                let mut v = word(q) >> r;
                if r != 0 {
                    v |= word(q + 1) << (64 - r);
                }
                let valid = (w - 64 * j).min(64);
                if valid < 64 {
                    v &= (1u64 << valid) - 1;
                }
                out.data[y * out.wpr + j] = v;
            }
        }
        out
    }

    pub fn get(&self, x: usize, y: usize) -> bool {
        self.data[y * self.wpr + x / 64] >> (x % 64) & 1 == 1
    }

    fn row(&self, y: usize) -> &[u64] {
        &self.data[y * self.wpr..(y + 1) * self.wpr]
    }

    pub fn count(&self) -> u64 {
        self.data.iter().map(|w| w.count_ones() as u64).sum()
    }

    fn clear_padding(&mut self) {
        let rem = self.width % 64;
        if rem == 0 || self.wpr == 0 {
            return;
        }
        let keep = (1u64 << rem) - 1;
        for y in 0..self.height {
            self.data[y * self.wpr + self.wpr - 1] &= keep;
        }
    }
}

/// `out[x] |= src[x + k]` (shift towards lower x).
fn or_shift_down(out: &mut [u64], src: &[u64], k: usize) {
    let (q, r) = (k / 64, k % 64);
    for (j, o) in out.iter_mut().enumerate() {
        let mut v = src.get(j + q).copied().unwrap_or(0) >> r;
        if r != 0 {
            v |= src.get(j + q + 1).copied().unwrap_or(0) << (64 - r);
        }
        *o |= v;
    }
}

/// `out[x] |= src[x - k]` (shift towards higher x); bits pushed into the padding are harmless
/// because only ANDs with clean-padded boundaries are counted.
fn or_shift_up(out: &mut [u64], src: &[u64], k: usize) {
    let (q, r) = (k / 64, k % 64);
    for j in q..out.len() {
        let mut v = src[j - q] << r;
        if r != 0 && j > q {
            v |= src[j - q - 1] >> (64 - r);
        }
        out[j] |= v;
    }
}

/// DAVIS `_seg2bmap` at the mask's own size: a pixel is boundary when it differs from its
/// right, lower or lower-right neighbour (outside the image counts as background), except that
/// the last row only compares right, the last column only compares down, and the bottom-right
/// pixel is never boundary.
pub fn seg2bmap(seg: &RowBits) -> RowBits {
    let (w, h, wpr) = (seg.width, seg.height, seg.wpr);
    let mut b = RowBits::new(w, h);
    if w == 0 || h == 0 {
        return b;
    }
    let zeros = vec![0u64; wpr];
    let mut e = vec![0u64; wpr];
    let mut se = vec![0u64; wpr];
    let (last_word, last_bit) = ((w - 1) / 64, (w - 1) % 64);
    for y in 0..h {
        let cur = seg.row(y);
        let below = if y + 1 < h { seg.row(y + 1) } else { &zeros };
        e.iter_mut().for_each(|v| *v = 0);
        se.iter_mut().for_each(|v| *v = 0);
        or_shift_down(&mut e, cur, 1);
        or_shift_down(&mut se, below, 1);
        let out = &mut b.data[y * wpr..(y + 1) * wpr];
        for j in 0..wpr {
            out[j] = if y + 1 < h {
                (cur[j] ^ e[j]) | (cur[j] ^ below[j]) | (cur[j] ^ se[j])
            } else {
                cur[j] ^ e[j]
            };
        }
        // Last column: seg ^ s only (s is 0 on the last row).
        let bit = 1u64 << last_bit;
        let v = (cur[last_word] ^ below[last_word]) & bit;
        out[last_word] = (out[last_word] & !bit) | v;
    }
    let bit = 1u64 << last_bit;
    b.data[(h - 1) * wpr + last_word] &= !bit;
    b.clear_padding();
    b
}

/// `popcount(a & dilate(b, disk(radius)))`: pixels of `a` within `radius` of a pixel of `b`.
fn count_near(a: &RowBits, b: &RowBits, radius: usize) -> u64 {
    let (h, wpr) = (b.height, b.wpr);
    let half = disk_half_widths(radius);
    // hdil[k][y]: row y of b dilated horizontally by k.
    let mut hdil: Vec<Vec<u64>> = Vec::with_capacity(radius + 1);
    hdil.push(b.data.clone());
    for k in 1..=radius {
        let mut next = hdil[k - 1].clone();
        for y in 0..h {
            let src = b.row(y);
            if src.iter().all(|v| *v == 0) {
                continue; // boundaries are sparse: most rows are empty
            }
            let out = &mut next[y * wpr..(y + 1) * wpr];
            or_shift_down(out, src, k);
            or_shift_up(out, src, k);
        }
        hdil.push(next);
    }
    let mut acc = vec![0u64; wpr];
    let mut total = 0u64;
    for y in 0..h {
        let arow = a.row(y);
        if arow.iter().all(|v| *v == 0) {
            continue;
        }
        acc.iter_mut().for_each(|v| *v = 0);
        let y0 = y.saturating_sub(radius);
        let y1 = (y + radius).min(h - 1);
        for ys in y0..=y1 {
            let k = half[ys + radius - y];
            let src = &hdil[k][ys * wpr..(ys + 1) * wpr];
            acc.iter_mut().zip(src).for_each(|(a, s)| *a |= s);
        }
        total += arow
            .iter()
            .zip(&acc)
            .map(|(x, d)| (x & d).count_ones() as u64)
            .sum::<u64>();
    }
    total
}

/// J and F of one frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct FrameScore {
    pub j: f64,
    pub f: f64,
}

pub fn frame_score(pred: &Mask, gt: &Mask) -> Result<FrameScore> {
    Ok(FrameScore {
        j: j_measure(pred, gt)?,
        f: f_measure(pred, gt)?,
    })
}

/// Mean, recall (fraction > 0.5) and decay (first-quarter mean minus last-quarter mean).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Statistics {
    pub mean: f64,
    pub recall: f64,
    pub decay: f64,
}

/// DAVIS `db_statistics`. Bin edges are `round(linspace(1, n, 5) + 1e-10) - 1` (numpy's
/// half-to-even rounding) and bin `i` is `values[e_i ..= e_(i+1)]`, so neighbouring bins share an
/// edge frame. The official code stores the edges as `uint8`, which wraps past 255 frames; we
/// keep full-width indices. Empty input gives NaN, as `np.nanmean` does.
pub fn db_statistics(values: &[f64]) -> Statistics {
    let n = values.len();
    if n == 0 {
        return Statistics {
            mean: f64::NAN,
            recall: f64::NAN,
            decay: f64::NAN,
        };
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let edges: Vec<usize> = super::cocoeval::linspace(1.0, n as f64, 5)
        .iter()
        .map(|x| ((x + 1e-10).round_ties_even() - 1.0) as usize)
        .collect();
    let bin = |i: usize| &values[edges[i]..=edges[i + 1].min(n - 1)];
    Statistics {
        mean: mean(values),
        recall: values.iter().filter(|v| **v > 0.5).count() as f64 / n as f64,
        decay: mean(bin(0)) - mean(bin(3)),
    }
}

/// Per-sequence summary in the DAVIS naming. Averages skip the first and last frame, as the
/// official evaluation does (the first frame is the given one in semi-supervised VOS).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct SequenceStats {
    pub n_frames: usize,
    #[serde(rename = "J_mean")]
    pub j_mean: f64,
    #[serde(rename = "J_recall")]
    pub j_recall: f64,
    #[serde(rename = "J_decay")]
    pub j_decay: f64,
    #[serde(rename = "F_mean")]
    pub f_mean: f64,
    #[serde(rename = "F_recall")]
    pub f_recall: f64,
    #[serde(rename = "F_decay")]
    pub f_decay: f64,
    #[serde(rename = "JF_mean")]
    pub jf_mean: f64,
}

impl SequenceStats {
    /// From the scores of every frame (first and last included; they are dropped here).
    pub fn from_frames(frames: &[FrameScore]) -> Self {
        let inner = if frames.len() > 2 {
            &frames[1..frames.len() - 1]
        } else {
            &[][..]
        };
        let j: Vec<f64> = inner.iter().map(|s| s.j).collect();
        let f: Vec<f64> = inner.iter().map(|s| s.f).collect();
        let (js, fs) = (db_statistics(&j), db_statistics(&f));
        SequenceStats {
            n_frames: frames.len(),
            j_mean: js.mean,
            j_recall: js.recall,
            j_decay: js.decay,
            f_mean: fs.mean,
            f_recall: fs.recall,
            f_decay: fs.decay,
            jf_mean: 0.5 * (js.mean + fs.mean),
        }
    }
}

/// Scores of a whole sequence.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SequenceEval {
    pub frames: Vec<FrameScore>,
    pub stats: SequenceStats,
}

/// J and F of every frame of a sequence and its DAVIS statistics.
pub fn evaluate_sequence(gt: &[Mask], pred: &[Mask]) -> Result<SequenceEval> {
    ensure!(
        gt.len() == pred.len(),
        "sequence lengths differ: {} ground-truth masks, {} predicted",
        gt.len(),
        pred.len()
    );
    let frames = gt
        .iter()
        .zip(pred)
        .enumerate()
        .map(|(i, (g, p))| frame_score(p, g).with_context(|| format!("frame {i}")))
        .collect::<Result<Vec<_>>>()?;
    let stats = SequenceStats::from_frames(&frames);
    Ok(SequenceEval { frames, stats })
}

/// Read a mask PNG: any non-zero sample is foreground. Palette PNGs are read as palette indices
/// (index 0 is background), not expanded to colours, which is how the DAVIS tools read OSVOS
/// results; grey images use the grey value and colour images any non-zero colour channel.
pub fn load_mask_png(path: &Path) -> Result<Mask> {
    let file = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let mut decoder = png::Decoder::new(BufReader::new(file));
    decoder.set_transformations(png::Transformations::IDENTITY);
    let mut reader = decoder
        .read_info()
        .with_context(|| format!("reading the PNG header of {}", path.display()))?;
    let size = reader
        .output_buffer_size()
        .with_context(|| format!("{} is too large", path.display()))?;
    let mut buf = vec![0u8; size];
    let info = reader
        .next_frame(&mut buf)
        .with_context(|| format!("decoding {}", path.display()))?;
    let (w, h) = (info.width as usize, info.height as usize);
    let bits = info.bit_depth as usize;
    use png::ColorType as C;
    let (samples, colour) = match info.color_type {
        C::Grayscale | C::Indexed => (1, 1),
        C::GrayscaleAlpha => (2, 1),
        C::Rgb => (3, 3),
        C::Rgba => (4, 3),
    };
    if bits == 8 && samples == 1 && info.line_size == w {
        // Grey or palette indices, one byte a pixel: the decoded buffer already is the mask.
        buf.truncate(w * h);
        return pack_nonzero(w, h, &buf)
            .with_context(|| format!("{}: inconsistent PNG size", path.display()));
    }
    let mut fg = vec![0u8; w * h];
    for y in 0..h {
        let row = &buf[y * info.line_size..(y + 1) * info.line_size];
        let out = &mut fg[y * w..(y + 1) * w];
        match bits {
            8 | 16 => {
                let bytes = bits / 8;
                let px = samples * bytes;
                for (x, o) in out.iter_mut().enumerate() {
                    let p = &row[x * px..x * px + colour * bytes];
                    *o = if p.iter().any(|v| *v != 0) { 255 } else { 0 };
                }
            }
            1 | 2 | 4 => {
                let per_byte = 8 / bits;
                let m = (1u8 << bits) - 1;
                for (x, o) in out.iter_mut().enumerate() {
                    let byte = row[x / per_byte];
                    let shift = 8 - bits * (x % per_byte + 1);
                    *o = if (byte >> shift) & m != 0 { 255 } else { 0 };
                }
            }
            _ => bail!("{}: unsupported PNG bit depth {bits}", path.display()),
        }
    }
    pack_nonzero(w, h, &fg).with_context(|| format!("{}: inconsistent PNG size", path.display()))
}

/// A mask of the non-zero bytes of a row-major `w × h` buffer, packed 64 pixels at a time
/// (`Mask::from_gray` tests and sets pixel by pixel, which dominated loading).
fn pack_nonzero(w: usize, h: usize, bytes: &[u8]) -> Result<Mask> {
    ensure!(
        bytes.len() == w * h,
        "{} bytes for {w}x{h} pixels",
        bytes.len()
    );
    const LOW7: u64 = 0x7f7f_7f7f_7f7f_7f7f;
    const HIGH: u64 = 0x8080_8080_8080_8080;
    // Eight bytes at a time (SWAR): the high bit of each byte is set iff the byte is non-zero,
    // then one multiply gathers the eight high bits into the top byte (bit i from byte i).
    fn pack8(b: &[u8; 8]) -> u64 {
        let x = u64::from_le_bytes(*b);
        let t = (((x & LOW7) + LOW7) | x) & HIGH;
        (t >> 7).wrapping_mul(0x0102_0408_1020_4080) >> 56
    }
    fn pack(c: &[u8]) -> u64 {
        let mut word = 0u64;
        for (i, v) in c.iter().enumerate() {
            word |= ((*v != 0) as u64) << i;
        }
        word
    }
    let chunks = bytes.chunks_exact(64);
    let rest = chunks.remainder();
    let mut words: Vec<u64> = Vec::with_capacity(bytes.len().div_ceil(64));
    for c in chunks {
        let mut word = 0u64;
        for (k, b) in c.chunks_exact(8).enumerate() {
            let b: &[u8; 8] = b.try_into().unwrap_or(&[0; 8]);
            word |= pack8(b) << (8 * k);
        }
        words.push(word);
    }
    if !rest.is_empty() {
        words.push(pack(rest));
    }
    Mask::from_words(w as u32, h as u32, words)
}

/// Sequences (sub-directories) of a DAVIS-layout root, sorted by name.
pub fn list_sequences(root: &Path) -> Result<Vec<String>> {
    let mut v = Vec::new();
    for e in std::fs::read_dir(root).with_context(|| format!("listing {}", root.display()))? {
        let e = e.with_context(|| format!("listing {}", root.display()))?;
        if e.path().is_dir() {
            v.push(e.file_name().to_string_lossy().into_owned());
        }
    }
    v.sort();
    ensure!(
        !v.is_empty(),
        "{} has no sequence directories",
        root.display()
    );
    Ok(v)
}

/// The `*.png` frames of a sequence directory, sorted by name (`00000.png`, `00001.png`, ...).
pub fn list_frames(dir: &Path) -> Result<Vec<String>> {
    let mut v = Vec::new();
    for e in std::fs::read_dir(dir).with_context(|| format!("listing {}", dir.display()))? {
        let e = e.with_context(|| format!("listing {}", dir.display()))?;
        let name = e.file_name().to_string_lossy().into_owned();
        if name.to_ascii_lowercase().ends_with(".png") {
            v.push(name);
        }
    }
    v.sort();
    ensure!(!v.is_empty(), "{} has no PNG frames", dir.display());
    Ok(v)
}

/// One evaluated sequence of a directory pair, with frame names (file stems).
#[derive(Clone, Debug, Serialize)]
pub struct SequenceReport {
    pub sequence: String,
    pub frame_names: Vec<String>,
    pub eval: SequenceEval,
}

/// Evaluate `<pred_root>/<seq>/NNNNN.png` against `<gt_root>/<seq>/NNNNN.png`. Every GT frame
/// must have a prediction of the same size; `on_frame` is called after each frame (progress).
pub fn evaluate_dirs(
    gt_root: &Path,
    pred_root: &Path,
    sequences: &[String],
    mut on_frame: impl FnMut(),
) -> Result<Vec<SequenceReport>> {
    let mut out = Vec::with_capacity(sequences.len());
    for seq in sequences {
        let gdir = gt_root.join(seq);
        let pdir = pred_root.join(seq);
        ensure!(
            gdir.is_dir(),
            "ground-truth sequence {} not found",
            gdir.display()
        );
        ensure!(
            pdir.is_dir(),
            "prediction sequence {} not found",
            pdir.display()
        );
        let names = list_frames(&gdir)?;
        let mut frames = Vec::with_capacity(names.len());
        for name in &names {
            let (gp, pp): (PathBuf, PathBuf) = (gdir.join(name), pdir.join(name));
            ensure!(
                pp.is_file(),
                "prediction {} missing (ground truth has {} frames in {})",
                pp.display(),
                names.len(),
                gdir.display()
            );
            let g = load_mask_png(&gp)?;
            let p = load_mask_png(&pp)?;
            frames
                .push(frame_score(&p, &g).with_context(|| {
                    format!("comparing {} with {}", pp.display(), gp.display())
                })?);
            on_frame();
        }
        let stats = SequenceStats::from_frames(&frames);
        out.push(SequenceReport {
            sequence: seq.clone(),
            frame_names: names
                .iter()
                .map(|n| {
                    n.trim_end_matches(".png")
                        .trim_end_matches(".PNG")
                        .to_string()
                })
                .collect(),
            eval: SequenceEval { frames, stats },
        });
    }
    Ok(out)
}

/// `{"<sequence>": {J_mean, J_recall, J_decay, F_mean, F_recall, F_decay, JF_mean, n_frames}}`.
pub fn stats_map(reports: &[SequenceReport]) -> BTreeMap<String, SequenceStats> {
    reports
        .iter()
        .map(|r| (r.sequence.clone(), r.eval.stats))
        .collect()
}

/// Per-frame CSV in the layout of the DAVIS reference file: `sequence,frame,J,F`.
pub fn per_frame_csv(reports: &[SequenceReport]) -> String {
    let mut s = String::from("sequence,frame,J,F\n");
    for r in reports {
        for (name, f) in r.frame_names.iter().zip(&r.eval.frames) {
            s.push_str(&format!("{},{},{:.6},{:.6}\n", r.sequence, name, f.j, f.f));
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bits(rows: &[&str]) -> RowBits {
        let (w, h) = (rows[0].len(), rows.len());
        let m = Mask::from_fn(w as u32, h as u32, |x, y| {
            rows[y as usize].as_bytes()[x as usize] == b'1'
        });
        RowBits::from_mask(&m)
    }

    fn render(b: &RowBits) -> Vec<String> {
        (0..b.height)
            .map(|y| {
                (0..b.width)
                    .map(|x| if b.get(x, y) { '1' } else { '0' })
                    .collect()
            })
            .collect()
    }

    #[test]
    fn disk_matches_skimage() {
        // skimage.morphology.disk(2) and disk(3) row widths (2·half + 1): 1 3 5 3 1, 1 5 5 7 5 5 1.
        assert_eq!(disk_half_widths(2), vec![0, 1, 2, 1, 0]);
        assert_eq!(disk_half_widths(3), vec![0, 2, 2, 3, 2, 2, 0]);
        // disk(8) row sums from skimage: 1 7 11 13 13 15 15 15 17 ...
        let widths: Vec<usize> = disk_half_widths(8).iter().map(|h| 2 * h + 1).collect();
        assert_eq!(
            widths,
            vec![
                1, 7, 11, 13, 13, 15, 15, 15, 17, 15, 15, 15, 13, 13, 11, 7, 1
            ]
        );
        assert_eq!(bound_pix(854, 480), 8);
    }

    #[test]
    fn seg2bmap_hand_checked() {
        // Row 0 is background but its lower / lower-right neighbours are set, so it is boundary
        // at x = 0..3 (x = 0 through the lower-right neighbour only); the last row compares only
        // to the right; the last column only downwards; the corner is never boundary.
        let seg = bits(&["000000", "011100", "011100", "000001", "110001"]);
        let expect = ["111100", "100100", "111111", "110010", "010010"];
        assert_eq!(render(&seg2bmap(&seg)), expect);
    }

    #[test]
    fn seg2bmap_across_word_boundaries() {
        // 130 px wide: a run crossing words 0/1 and touching the last column.
        let m = Mask::from_fn(130, 3, |x, y| y == 1 && (60..70).contains(&x) || x == 129);
        let b = seg2bmap(&RowBits::from_mask(&m));
        let naive = |x: usize, y: usize| -> bool {
            let (w, h) = (130usize, 3usize);
            let s = |x: usize, y: usize| x < w && y < h && m.get(x as u32, y as u32);
            let v = s(x, y);
            if y == h - 1 && x == w - 1 {
                false
            } else if y == h - 1 {
                v ^ s(x + 1, y)
            } else if x == w - 1 {
                v ^ s(x, y + 1)
            } else {
                (v ^ s(x + 1, y)) | (v ^ s(x, y + 1)) | (v ^ s(x + 1, y + 1))
            }
        };
        for y in 0..3 {
            for x in 0..130 {
                assert_eq!(b.get(x, y), naive(x, y), "at ({x}, {y})");
            }
        }
    }

    #[test]
    fn dilation_counts_match_brute_force() {
        let a = Mask::from_fn(150, 40, |x, y| (x * 7 + y * 13) % 23 == 0);
        let b = Mask::from_fn(150, 40, |x, y| (x * 3 + y * 5) % 31 == 0);
        let (ra, rb) = (RowBits::from_mask(&a), RowBits::from_mask(&b));
        for radius in [0usize, 1, 3, 8] {
            let half = disk_half_widths(radius);
            let mut brute = 0u64;
            for y in 0..40i64 {
                for x in 0..150i64 {
                    if !a.get(x as u32, y as u32) {
                        continue;
                    }
                    let r = radius as i64;
                    let near = (-r..=r).any(|dy| {
                        let hw = half[(dy + r) as usize] as i64;
                        (-hw..=hw).any(|dx| {
                            let (xx, yy) = (x + dx, y + dy);
                            (0..150).contains(&xx)
                                && (0..40).contains(&yy)
                                && b.get(xx as u32, yy as u32)
                        })
                    });
                    brute += near as u64;
                }
            }
            assert_eq!(count_near(&ra, &rb, radius), brute, "radius {radius}");
        }
    }

    #[test]
    fn f_measure_special_cases() {
        let empty = Mask::new(40, 30);
        let sq = Mask::from_fn(40, 30, |x, y| (10..20).contains(&x) && (5..15).contains(&y));
        assert_eq!(f_measure(&empty, &empty).unwrap(), 1.0);
        assert_eq!(f_measure(&empty, &sq).unwrap(), 0.0);
        assert_eq!(f_measure(&sq, &empty).unwrap(), 0.0);
        assert_eq!(f_measure(&sq, &sq).unwrap(), 1.0);
        assert_eq!(j_measure(&empty, &empty).unwrap(), 1.0);
        // Far apart: radius ceil(0.008 · 50) = 1, no boundary pixel near the other.
        let far = Mask::from_fn(40, 30, |x, y| {
            (30..38).contains(&x) && (20..28).contains(&y)
        });
        assert_eq!(f_measure(&sq, &far).unwrap(), 0.0);
        assert!(f_measure(&sq, &Mask::new(4, 4)).is_err());
    }

    #[test]
    fn packing_matches_per_pixel() {
        let bytes: Vec<u8> = (0..(131 * 7))
            .map(|i: u32| [0u8, 1, 255, 0, 128, 0, 0, 7][(i * 37 % 8) as usize])
            .collect();
        let m = pack_nonzero(131, 7, &bytes).unwrap();
        for (i, b) in bytes.iter().enumerate() {
            assert_eq!(m.get_index(i), *b != 0, "pixel {i}");
        }
        assert!(pack_nonzero(131, 8, &bytes).is_err());
        assert!(Mask::from_words(3, 3, vec![0, 0]).is_err());
        assert_eq!(Mask::from_words(3, 3, vec![u64::MAX]).unwrap().area(), 9);
    }

    #[test]
    fn statistics_bins() {
        // n = 8: linspace(1, 8, 5) = 1, 2.75, 4.5, 6.25, 8; the +1e-10 makes 4.5 round up to 5
        // despite numpy's half-to-even; minus one: edges 0, 2, 4, 5, 7.
        let v = [1.0, 1.0, 0.9, 0.2, 0.2, 0.0, 0.0, 0.4];
        let s = db_statistics(&v);
        assert!((s.mean - 3.7 / 8.0).abs() < 1e-12);
        assert_eq!(s.recall, 3.0 / 8.0);
        // first bin v[0..=2] mean 2.9/3, last bin v[5..=7] mean 0.4/3
        assert!(
            (s.decay - (2.9 / 3.0 - 0.4 / 3.0)).abs() < 1e-12,
            "{}",
            s.decay
        );
        assert!(db_statistics(&[]).mean.is_nan());
        assert_eq!(db_statistics(&[0.7]).decay, 0.0);
    }
}
