//! Bounding-box evaluation reproducing pycocotools' `COCOeval(iouType='bbox')` exactly.
//!
//! The structure follows `evaluate` → `accumulate` → `summarize` of `cocoeval.py`, and every
//! numeric step is done in the same order and precision (f64), so the 12 summary numbers agree to
//! rounding error. The deliberate quirks we keep, because parity is the contract:
//! * thresholds come from `np.linspace` (0.8999999999999999, not 0.9) and an IoU is compared
//!   with `>= min(t, 1 - 1e-10)`;
//! * ties in score keep input order (numpy's stable mergesort), both per image and when the
//!   images of a category are pooled (pooled in ascending image id, as pycocotools does);
//! * a detection matched to a GT whose `id` is 0 counts as unmatched in `accumulate`
//!   (pycocotools tests the stored GT id for truth).
//!
//! We do not use the `hotcoco` crate: its documented agreement with pycocotools is "within
//! 0.003", not the 1e-6 we promise, and its API has changed at every minor version.

use anyhow::{Result, ensure};
use serde::Serialize;

use super::prf::{Prf, PrfCounts, prf_from_counts};
use crate::coco::{CocoDetection, CocoGt, GtIndex, validate_results};

/// `np.linspace(start, stop, num)` bit for bit: `i * ((stop - start) / (num - 1)) + start`,
/// with the last element set to `stop`.
pub fn linspace(start: f64, stop: f64, num: usize) -> Vec<f64> {
    if num == 0 {
        return Vec::new();
    }
    if num == 1 {
        return vec![start];
    }
    let step = (stop - start) / (num - 1) as f64;
    let mut v: Vec<f64> = (0..num).map(|i| i as f64 * step + start).collect();
    v[num - 1] = stop;
    v
}

/// An object-area range `[min, max]` (inclusive, as pycocotools tests `area < min or area > max`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct AreaRange {
    pub min: f64,
    pub max: f64,
}

/// Evaluation parameters; `Default` is pycocotools' `Params(iouType='bbox')`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Params {
    pub iou_thrs: Vec<f64>,
    pub rec_thrs: Vec<f64>,
    /// Ascending; the summary reads `[1, 10, 100]` positions 0, 1, 2.
    pub max_dets: [usize; 3],
    /// all, small, medium, large.
    pub area_ranges: [AreaRange; 4],
    /// Score threshold of the P/R/F1 numbers (COCO AP ignores it).
    pub score_threshold: f64,
}

pub const AREA_LABELS: [&str; 4] = ["all", "small", "medium", "large"];

impl Default for Params {
    fn default() -> Self {
        let r = |min: f64, max: f64| AreaRange { min, max };
        Self {
            iou_thrs: linspace(0.5, 0.95, 10),
            rec_thrs: linspace(0.0, 1.0, 101),
            max_dets: [1, 10, 100],
            area_ranges: [
                r(0.0, 1e10),
                r(0.0, 1024.0),
                r(1024.0, 9216.0),
                r(9216.0, 1e10),
            ],
            score_threshold: 0.5,
        }
    }
}

impl Params {
    fn validate(&self) -> Result<()> {
        ensure!(!self.iou_thrs.is_empty(), "params: iou_thrs is empty");
        ensure!(!self.rec_thrs.is_empty(), "params: rec_thrs is empty");
        ensure!(
            self.iou_thrs.iter().all(|t| (0.0..=1.0).contains(t)),
            "params: iou_thrs must lie in [0, 1], got {:?}",
            self.iou_thrs
        );
        ensure!(
            self.max_dets.windows(2).all(|w| w[0] <= w[1]),
            "params: max_dets must be ascending, got {:?}",
            self.max_dets
        );
        ensure!(
            self.score_threshold.is_finite(),
            "params: score_threshold must be finite, got {}",
            self.score_threshold
        );
        Ok(())
    }
}

/// The 12 numbers of `COCOeval.summarize()`; -1 where there is no GT in the range.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Summary {
    /// AP@[.5:.95], area all, 100 detections.
    pub map: f64,
    pub map50: f64,
    pub map75: f64,
    pub map_small: f64,
    pub map_medium: f64,
    pub map_large: f64,
    pub mar1: f64,
    pub mar10: f64,
    pub mar100: f64,
    pub mar_small: f64,
    pub mar_medium: f64,
    pub mar_large: f64,
}

impl Summary {
    /// In pycocotools' `stats` order.
    pub fn stats(&self) -> [f64; 12] {
        [
            self.map,
            self.map50,
            self.map75,
            self.map_small,
            self.map_medium,
            self.map_large,
            self.mar1,
            self.mar10,
            self.mar100,
            self.mar_small,
            self.mar_medium,
            self.mar_large,
        ]
    }
}

/// Metrics of one category. COCO numbers are -1 when the category has no (non-crowd) GT.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ClassMetrics {
    pub category_id: i64,
    pub name: String,
    pub n_gt: usize,
    pub n_detections: usize,
    /// AP@[.5:.95], area all, 100 detections.
    pub ap: f64,
    pub ap50: f64,
    /// AR@[.5:.95], area all, 100 detections.
    pub ar100: f64,
    /// P/R/F1 of this class at the score threshold, averaged over the IoU thresholds.
    pub precision: f64,
    pub recall: f64,
    pub f1: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Counts {
    pub images: usize,
    pub categories: usize,
    pub gt: usize,
    pub gt_crowd: usize,
    pub detections: usize,
}

/// Everything `evaluate` computes. `precision` and `recall` are pycocotools' `eval['precision']`
/// `[T,R,K,A,M]` and `eval['recall']` `[T,K,A,M]`, row-major, for PR curves.
#[derive(Clone, Debug, Serialize)]
pub struct CocoEvalResult {
    #[serde(flatten)]
    pub summary: Summary,
    #[serde(flatten)]
    pub prf: Prf,
    pub per_class: Vec<ClassMetrics>,
    pub counts: Counts,
    #[serde(skip)]
    pub params: Params,
    #[serde(skip)]
    pub precision: Vec<f64>,
    #[serde(skip)]
    pub recall: Vec<f64>,
}

impl CocoEvalResult {
    /// Dimensions `[T, R, K, A, M]` of [`CocoEvalResult::precision`].
    pub fn dims(&self) -> [usize; 5] {
        [
            self.params.iou_thrs.len(),
            self.params.rec_thrs.len(),
            self.per_class.len(),
            4,
            3,
        ]
    }
}

/// Detection state of one detection at one (area range, IoU threshold), after matching.
const IGNORED: u8 = 0;
const TP: u8 = 1;
const FP: u8 = 2;

/// Per (category, image) cell with any GT or detection: what `evaluateImg` returns for each
/// area range, in the compact form `accumulate` needs.
struct CellEval {
    /// Scores of the kept detections, descending (stable), at most `max_dets[2]`.
    scores: Vec<f64>,
    /// Non-ignored GT count per area range.
    npig: [usize; 4],
    /// `[A][T][D]` detection states.
    states: Vec<u8>,
}

/// Working buffers reused from cell to cell.
#[derive(Default)]
struct Scratch {
    order: Vec<usize>,
    ious: Vec<f64>,
    gt_order: Vec<usize>,
    gt_ignore: Vec<bool>,
    gt_matched: Vec<bool>,
    det_area: Vec<f64>,
    det_out: Vec<bool>,
}

/// pycocotools' `maskUtils.iou` for boxes (`maskApi.c: bbIou`), same operation order.
#[inline]
pub fn bbox_iou(d: &[f64; 4], g: &[f64; 4], crowd: bool) -> f64 {
    let w = (d[2] + d[0]).min(g[2] + g[0]) - d[0].max(g[0]);
    if w <= 0.0 {
        return 0.0;
    }
    let h = (d[3] + d[1]).min(g[3] + g[1]) - d[1].max(g[1]);
    if h <= 0.0 {
        return 0.0;
    }
    let i = w * h;
    let da = d[2] * d[3];
    let u = if crowd { da } else { da + g[2] * g[3] - i };
    i / u
}

/// Descending by score with ties in input order; `sort_by` is stable like numpy's mergesort
/// of `-score` (and unlike `total_cmp`, treats -0.0 and 0.0 as equal, as numpy does).
fn by_score_desc(a: f64, b: f64) -> std::cmp::Ordering {
    b.partial_cmp(&a).unwrap_or(std::cmp::Ordering::Equal)
}

/// Group item indices by cell `k * n_img + i`, keeping input order within a cell (CSR layout).
fn group_by_cell(
    cells: impl Iterator<Item = usize> + Clone,
    n_cells: usize,
) -> (Vec<usize>, Vec<u32>) {
    let mut start = vec![0usize; n_cells + 1];
    for c in cells.clone() {
        start[c + 1] += 1;
    }
    for c in 0..n_cells {
        start[c + 1] += start[c];
    }
    let mut fill = start.clone();
    let mut items = vec![0u32; start[n_cells]];
    for (idx, c) in cells.enumerate() {
        items[fill[c]] = idx as u32;
        fill[c] += 1;
    }
    (start, items)
}

/// COCO bbox evaluation plus P/R/F1 at `params.score_threshold`.
///
/// Only images listed in `gt.images` and categories in `gt.categories` are evaluated, as in
/// pycocotools; results on other images or categories are an error (see [`validate_results`]).
pub fn evaluate(gt: &CocoGt, dets: &[CocoDetection], params: &Params) -> Result<CocoEvalResult> {
    params.validate()?;
    gt.validate()?;
    validate_results(gt, dets)?;
    let index = GtIndex::new(gt);
    let (n_img, n_cat) = (index.img_ids.len(), index.cat_ids.len());
    let n_cells = n_img * n_cat;
    let cell_of = |img: i64, cat: i64| -> usize {
        // Validated above: both ids are present.
        let i = index.image(img).unwrap_or(0);
        let k = index.category(cat).unwrap_or(0);
        k * n_img + i
    };
    let (gt_start, gt_items) = group_by_cell(
        gt.annotations
            .iter()
            .map(|a| cell_of(a.image_id, a.category_id)),
        n_cells,
    );
    let (dt_start, dt_items) = group_by_cell(
        dets.iter().map(|d| cell_of(d.image_id, d.category_id)),
        n_cells,
    );

    let t_len = params.iou_thrs.len();
    let max_det = params.max_dets[2];
    let mut scratch = Scratch::default();
    let mut prf_counts = vec![PrfCounts::new(t_len); n_cat];
    // Per category, its cells in ascending image order (the order `accumulate` pools them in).
    let mut cells: Vec<Vec<CellEval>> = (0..n_cat).map(|_| Vec::new()).collect();
    for k in 0..n_cat {
        for i in 0..n_img {
            let c = k * n_img + i;
            let g = &gt_items[gt_start[c]..gt_start[c + 1]];
            let d = &dt_items[dt_start[c]..dt_start[c + 1]];
            if g.is_empty() && d.is_empty() {
                continue;
            }
            let cell = evaluate_cell(
                gt,
                dets,
                g,
                d,
                params,
                max_det,
                &mut scratch,
                &mut prf_counts[k],
            );
            cells[k].push(cell);
        }
    }

    let (precision, recall) = accumulate(&cells, params);
    let summary = summarize(&precision, &recall, params, n_cat);

    let r_len = params.rec_thrs.len();
    let mut per_class = Vec::with_capacity(n_cat);
    for (k, cat_id) in index.cat_ids.iter().enumerate() {
        let name = gt
            .categories
            .iter()
            .find(|c| c.id == *cat_id)
            .map(|c| c.name.clone())
            .unwrap_or_default();
        let ap = mean_valid(
            (0..t_len)
                .flat_map(|t| (0..r_len).map(move |r| (t, r)))
                .map(|(t, r)| precision[p_index(t, r, k, 0, 2, r_len, n_cat)]),
        );
        let ap50 = mean_valid((0..r_len).map(|r| precision[p_index(0, r, k, 0, 2, r_len, n_cat)]));
        let ar100 = mean_valid((0..t_len).map(|t| recall[r_index(t, k, 0, 2, n_cat)]));
        let prf = prf_from_counts(&prf_counts[k], params);
        let c0 = k * n_img;
        per_class.push(ClassMetrics {
            category_id: *cat_id,
            name,
            n_gt: gt_start[c0 + n_img] - gt_start[c0],
            n_detections: dt_start[c0 + n_img] - dt_start[c0],
            ap,
            ap50,
            ar100,
            precision: prf.precision,
            recall: prf.recall,
            f1: prf.f1,
        });
    }
    let mut total = PrfCounts::new(t_len);
    for c in &prf_counts {
        total.add(c);
    }
    Ok(CocoEvalResult {
        summary,
        prf: prf_from_counts(&total, params),
        per_class,
        counts: Counts {
            images: n_img,
            categories: n_cat,
            gt: gt.annotations.len(),
            gt_crowd: gt.annotations.iter().filter(|a| a.iscrowd == 1).count(),
            detections: dets.len(),
        },
        params: params.clone(),
        precision,
        recall,
    })
}

/// `computeIoU` + `evaluateImg` for every area range of one (image, category), plus the P/R/F1
/// counts of the cell.
#[allow(clippy::too_many_arguments)]
fn evaluate_cell(
    gt: &CocoGt,
    dets: &[CocoDetection],
    g_idx: &[u32],
    d_idx: &[u32],
    params: &Params,
    max_det: usize,
    s: &mut Scratch,
    prf: &mut PrfCounts,
) -> CellEval {
    let gts: Vec<&crate::coco::CocoAnnotation> =
        g_idx.iter().map(|&j| &gt.annotations[j as usize]).collect();
    s.order.clear();
    s.order.extend(d_idx.iter().map(|&j| j as usize));
    s.order
        .sort_by(|&a, &b| by_score_desc(dets[a].score, dets[b].score));
    let n_g = gts.len();
    let n_all = s.order.len();
    let n_prf = s
        .order
        .iter()
        .take_while(|&&j| dets[j].score >= params.score_threshold)
        .count();
    let n_d = n_all.min(max_det);
    // IoU rows for every detection either part needs; COCO reads the first `n_d`.
    let n_rows = n_d.max(n_prf);
    s.ious.clear();
    for &j in &s.order[..n_rows] {
        let db = &dets[j].bbox;
        for g in &gts {
            s.ious.push(bbox_iou(db, &g.bbox, g.iscrowd == 1));
        }
    }
    s.det_area.clear();
    s.det_area.extend(
        s.order[..n_d]
            .iter()
            .map(|&j| dets[j].bbox[2] * dets[j].bbox[3]),
    );

    let t_len = params.iou_thrs.len();
    let mut cell = CellEval {
        scores: s.order[..n_d].iter().map(|&j| dets[j].score).collect(),
        npig: [0; 4],
        states: vec![IGNORED; 4 * t_len * n_d],
    };
    for (a, rng) in params.area_ranges.iter().enumerate() {
        s.gt_ignore.clear();
        s.gt_ignore.extend(
            gts.iter()
                .map(|g| g.iscrowd == 1 || g.area < rng.min || g.area > rng.max),
        );
        cell.npig[a] = s.gt_ignore.iter().filter(|ig| !**ig).count();
        // Stable argsort of the ignore flags: regular GT first, ignored last.
        s.gt_order.clear();
        s.gt_order.extend((0..n_g).filter(|&j| !s.gt_ignore[j]));
        s.gt_order.extend((0..n_g).filter(|&j| s.gt_ignore[j]));
        s.det_out.clear();
        s.det_out
            .extend(s.det_area.iter().map(|&ar| ar < rng.min || ar > rng.max));
        if n_g == 0 {
            // Nothing to match: unmatched detections are FP unless outside the area range.
            let row = &mut cell.states[a * t_len * n_d..(a + 1) * t_len * n_d];
            for (j, st) in row.iter_mut().enumerate() {
                *st = if s.det_out[j % n_d] { IGNORED } else { FP };
            }
            continue;
        }
        for (t, thr) in params.iou_thrs.iter().enumerate() {
            let thr = thr.min(1.0 - 1e-10);
            s.gt_matched.clear();
            s.gt_matched.resize(n_g, false);
            let states = &mut cell.states[(a * t_len + t) * n_d..(a * t_len + t + 1) * n_d];
            for (di, state) in states.iter_mut().enumerate() {
                let out_of_range = s.det_out[di];
                let row = &s.ious[di * n_g..(di + 1) * n_g];
                let mut best = thr;
                let mut m: Option<usize> = None;
                for &gj in &s.gt_order {
                    let crowd = gts[gj].iscrowd == 1;
                    if s.gt_matched[gj] && !crowd {
                        continue;
                    }
                    if let Some(mj) = m
                        && !s.gt_ignore[mj]
                        && s.gt_ignore[gj]
                    {
                        break;
                    }
                    if row[gj] < best {
                        continue;
                    }
                    best = row[gj];
                    m = Some(gj);
                }
                *state = match m {
                    None if out_of_range => IGNORED,
                    None => FP,
                    Some(mj) => {
                        s.gt_matched[mj] = true;
                        let ignored = s.gt_ignore[mj];
                        if gts[mj].id != 0 {
                            if ignored { IGNORED } else { TP }
                        } else if ignored || out_of_range {
                            IGNORED
                        } else {
                            FP
                        }
                    }
                };
            }
        }
    }
    super::prf::count_cell(
        &gts,
        &s.ious,
        n_prf,
        &params.iou_thrs,
        &mut s.gt_matched,
        prf,
    );
    cell
}

#[inline]
fn p_index(t: usize, r: usize, k: usize, a: usize, m: usize, r_len: usize, k_len: usize) -> usize {
    (((t * r_len + r) * k_len + k) * 4 + a) * 3 + m
}

#[inline]
fn r_index(t: usize, k: usize, a: usize, m: usize, k_len: usize) -> usize {
    ((t * k_len + k) * 4 + a) * 3 + m
}

/// `COCOeval.accumulate()`: per category, pool the images' detections, sort by score (stable),
/// and compute the interpolated precision at each recall threshold.
fn accumulate(cells: &[Vec<CellEval>], params: &Params) -> (Vec<f64>, Vec<f64>) {
    let (t_len, r_len, k_len) = (params.iou_thrs.len(), params.rec_thrs.len(), cells.len());
    let mut precision = vec![-1.0; t_len * r_len * k_len * 4 * 3];
    let mut recall = vec![-1.0; t_len * k_len * 4 * 3];
    // (score, cell, detection rank in its image)
    let mut pooled: Vec<(f64, u32, u32)> = Vec::new();
    let mut states: Vec<u8> = Vec::new();
    let mut pr: Vec<f64> = Vec::new();
    let mut rc: Vec<f64> = Vec::new();
    for (k, kcells) in cells.iter().enumerate() {
        if kcells.is_empty() {
            continue;
        }
        pooled.clear();
        for (ci, cell) in kcells.iter().enumerate() {
            pooled.extend(
                cell.scores
                    .iter()
                    .enumerate()
                    .map(|(d, sc)| (*sc, ci as u32, d as u32)),
            );
        }
        // Cells are in ascending image order and detections in rank order, so a stable sort
        // reproduces the argsort of the concatenation. Filtering the sorted list by rank < maxDet
        // equals sorting the truncated concatenation, since stability preserves relative order.
        pooled.sort_by(|a, b| by_score_desc(a.0, b.0));
        let n = pooled.len();
        for a in 0..4 {
            let npig: usize = kcells.iter().map(|c| c.npig[a]).sum();
            if npig == 0 {
                continue;
            }
            // Gather this area range's states into pooled order once: `[T][n]`, contiguous.
            states.clear();
            states.resize(t_len * n, IGNORED);
            for (j, &(_, ci, d)) in pooled.iter().enumerate() {
                let cell = &kcells[ci as usize];
                let n_d = cell.scores.len();
                for t in 0..t_len {
                    states[t * n + j] = cell.states[(a * t_len + t) * n_d + d as usize];
                }
            }
            for (m, &max_det) in params.max_dets.iter().enumerate() {
                for t in 0..t_len {
                    // Precision only rises at a true positive and recall only changes there, so
                    // the interpolated precision at a recall threshold (the max of `pr` from the
                    // first index with `rc >= thr` on) is a max over true-positive positions.
                    // Computing `pr`/`rc` only at those positions gives the same f64 values as
                    // pycocotools' full arrays, without a division per detection.
                    rc.clear();
                    pr.clear();
                    let (mut tp, mut fp, mut nd) = (0.0f64, 0.0f64, 0usize);
                    for (&(_, _, d), &st) in pooled.iter().zip(&states[t * n..(t + 1) * n]) {
                        if d as usize >= max_det {
                            continue;
                        }
                        nd += 1;
                        match st {
                            TP => {
                                tp += 1.0;
                                rc.push(tp / npig as f64);
                                pr.push(tp / (fp + tp + f64::EPSILON));
                            }
                            FP => fp += 1.0,
                            _ => {}
                        }
                    }
                    recall[r_index(t, k, a, m, k_len)] =
                        if nd > 0 { tp / npig as f64 } else { 0.0 };
                    for i in (1..pr.len()).rev() {
                        if pr[i] > pr[i - 1] {
                            pr[i - 1] = pr[i];
                        }
                    }
                    for (ri, thr) in params.rec_thrs.iter().enumerate() {
                        // np.searchsorted(rc, thr, side='left') over the full array lands on
                        // the first true positive reaching `thr` (or on index 0 for thr <= 0,
                        // where the suffix max is again the max over true positives).
                        let pi = rc.partition_point(|v| v < thr);
                        let q = if pi < pr.len() { pr[pi] } else { 0.0 };
                        precision[p_index(t, ri, k, a, m, r_len, k_len)] = q;
                    }
                }
            }
        }
    }
    (precision, recall)
}

/// Mean of the values > -1, or -1 when there are none (`summarize`'s `np.mean(s[s>-1])`).
fn mean_valid(values: impl Iterator<Item = f64>) -> f64 {
    let (mut sum, mut n) = (0.0f64, 0usize);
    for v in values {
        if v > -1.0 {
            sum += v;
            n += 1;
        }
    }
    if n == 0 { -1.0 } else { sum / n as f64 }
}

/// `COCOeval.summarize()` for detections.
fn summarize(precision: &[f64], recall: &[f64], params: &Params, k_len: usize) -> Summary {
    let (t_len, r_len) = (params.iou_thrs.len(), params.rec_thrs.len());
    // `np.where(iouThr == p.iouThrs)`: exact equality, so 0.5 and 0.75 must be in the grid.
    let ts = |iou: Option<f64>| -> Vec<usize> {
        (0..t_len)
            .filter(|&t| iou.is_none_or(|v| params.iou_thrs[t] == v))
            .collect()
    };
    let ap = |iou: Option<f64>, a: usize, m: usize| -> f64 {
        let ts = ts(iou);
        mean_valid(ts.iter().flat_map(|&t| {
            (0..r_len).flat_map(move |r| {
                (0..k_len).map(move |k| precision[p_index(t, r, k, a, m, r_len, k_len)])
            })
        }))
    };
    let ar = |a: usize, m: usize| -> f64 {
        mean_valid(
            (0..t_len).flat_map(|t| (0..k_len).map(move |k| recall[r_index(t, k, a, m, k_len)])),
        )
    };
    Summary {
        map: ap(None, 0, 2),
        map50: ap(Some(0.5), 0, 2),
        map75: ap(Some(0.75), 0, 2),
        map_small: ap(None, 1, 2),
        map_medium: ap(None, 2, 2),
        map_large: ap(None, 3, 2),
        mar1: ar(0, 0),
        mar10: ar(0, 1),
        mar100: ar(0, 2),
        mar_small: ar(1, 2),
        mar_medium: ar(2, 2),
        mar_large: ar(3, 2),
    }
}

/// pycocotools' summary lines, then P/R/F1 and a per-class table.
pub fn format_table(r: &CocoEvalResult) -> String {
    use std::fmt::Write;
    let p = &r.params;
    let md = p.max_dets;
    let rows: [(bool, Option<f64>, usize, usize); 12] = [
        (true, None, 0, md[2]),
        (true, Some(0.5), 0, md[2]),
        (true, Some(0.75), 0, md[2]),
        (true, None, 1, md[2]),
        (true, None, 2, md[2]),
        (true, None, 3, md[2]),
        (false, None, 0, md[0]),
        (false, None, 0, md[1]),
        (false, None, 0, md[2]),
        (false, None, 1, md[2]),
        (false, None, 2, md[2]),
        (false, None, 3, md[2]),
    ];
    let mut s = String::new();
    let first = p.iou_thrs.first().copied().unwrap_or(0.0);
    let last = p.iou_thrs.last().copied().unwrap_or(0.0);
    for ((is_ap, iou, a, m), v) in rows.iter().zip(r.summary.stats()) {
        let (title, kind) = if *is_ap {
            ("Average Precision", "(AP)")
        } else {
            ("Average Recall", "(AR)")
        };
        let iou_str = match iou {
            None => format!("{first:0.2}:{last:0.2}"),
            Some(t) => format!("{t:0.2}"),
        };
        let _ = writeln!(
            s,
            " {title:<18} {kind} @[ IoU={iou_str:<9} | area={:>6} | maxDets={m:>3} ] = {v:0.3}",
            AREA_LABELS[*a]
        );
    }
    let _ = writeln!(
        s,
        "\n P/R/F1 at score >= {}, averaged over IoU {first:0.2}:{last:0.2}: precision = {:0.4}  recall = {:0.4}  F1 = {:0.4}",
        r.prf.score_threshold, r.prf.precision, r.prf.recall, r.prf.f1
    );
    let _ = writeln!(
        s,
        "\n {:>6}  {:<20} {:>6} {:>6} {:>7} {:>7} {:>7} {:>7} {:>7} {:>7}",
        "cat_id", "name", "gt", "dets", "AP", "AP50", "AR100", "P", "R", "F1"
    );
    for c in &r.per_class {
        let name: String = c.name.chars().take(20).collect();
        let _ = writeln!(
            s,
            " {:>6}  {:<20} {:>6} {:>6} {:>7.4} {:>7.4} {:>7.4} {:>7.4} {:>7.4} {:>7.4}",
            c.category_id,
            name,
            c.n_gt,
            c.n_detections,
            c.ap,
            c.ap50,
            c.ar100,
            c.precision,
            c.recall,
            c.f1
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::coco::{CocoAnnotation, CocoCategory, CocoImage};

    #[test]
    fn linspace_matches_numpy_rounding() {
        let t = linspace(0.5, 0.95, 10);
        // numpy: [0.5, 0.55, 0.6, 0.65, 0.7, 0.75, 0.8, 0.85, 0.8999999999999999, 0.95]
        assert_eq!(t[5], 0.75);
        assert_eq!(t[8], 0.8999999999999999);
        assert_ne!(t[8], 0.9);
        assert_eq!(t[9], 0.95);
        let r = linspace(0.0, 1.0, 101);
        assert_eq!(r[7].to_bits(), 0x3fb1eb851eb851ec); // 0x1.1eb851eb851ecp-4 from numpy
        assert_eq!(r[100], 1.0);
    }

    #[test]
    fn bbox_iou_known_values() {
        let g = [0.0, 0.0, 10.0, 10.0];
        assert_eq!(bbox_iou(&[0.0, 0.0, 10.0, 20.0], &g, false), 0.5);
        assert_eq!(bbox_iou(&[5.0, 0.0, 10.0, 10.0], &g, false), 50.0 / 150.0);
        assert_eq!(bbox_iou(&[10.0, 0.0, 10.0, 10.0], &g, false), 0.0);
        // Crowd: intersection over the detection's area.
        assert_eq!(bbox_iou(&[5.0, 5.0, 2.0, 2.0], &g, true), 1.0);
    }

    fn tiny_gt() -> CocoGt {
        let ann = |id, img, bbox: [f64; 4]| CocoAnnotation {
            id,
            image_id: img,
            category_id: 1,
            bbox,
            area: bbox[2] * bbox[3],
            iscrowd: 0,
            segmentation: None,
        };
        CocoGt {
            info: None,
            images: (1..=2)
                .map(|id| CocoImage {
                    id,
                    file_name: None,
                    width: None,
                    height: None,
                    frame_index: None,
                })
                .collect(),
            annotations: vec![
                ann(1, 1, [0.0, 0.0, 100.0, 100.0]),
                ann(2, 2, [0.0, 0.0, 100.0, 100.0]),
            ],
            categories: vec![CocoCategory {
                id: 1,
                name: "a".into(),
                supercategory: None,
            }],
        }
    }

    #[test]
    fn perfect_and_half_detections() {
        let gt = tiny_gt();
        let det = |img, bbox, score| CocoDetection {
            image_id: img,
            category_id: 1,
            bbox,
            score,
        };
        let perfect: Vec<CocoDetection> = gt
            .annotations
            .iter()
            .map(|a| det(a.image_id, a.bbox, 0.9))
            .collect();
        let r = evaluate(&gt, &perfect, &Params::default()).unwrap();
        assert_eq!(r.summary.map, 1.0);
        assert_eq!(r.summary.mar1, 1.0);
        assert_eq!(r.summary.map_small, -1.0);
        assert_eq!((r.prf.precision, r.prf.recall, r.prf.f1), (1.0, 1.0, 1.0));

        // One hit (score 0.9) and one miss (score 0.8, wrong place): precision 1 up to recall
        // 0.5, then no more recall: AP = 51/101 at every IoU threshold.
        let half = vec![
            det(1, [0.0, 0.0, 100.0, 100.0], 0.9),
            det(2, [300.0, 300.0, 50.0, 50.0], 0.8),
        ];
        let r = evaluate(&gt, &half, &Params::default()).unwrap();
        assert!(
            (r.summary.map - 51.0 / 101.0).abs() < 1e-12,
            "{}",
            r.summary.map
        );
        assert_eq!(r.summary.mar100, 0.5);
        assert_eq!((r.prf.precision, r.prf.recall), (0.5, 0.5));
    }

    #[test]
    fn bad_results_are_named() {
        let gt = tiny_gt();
        let bad = |bbox: [f64; 4], score: f64, img: i64| {
            let d = vec![CocoDetection {
                image_id: img,
                category_id: 1,
                bbox,
                score,
            }];
            format!("{:#}", evaluate(&gt, &d, &Params::default()).unwrap_err())
        };
        assert!(bad([0.0, 0.0, -1.0, 5.0], 0.5, 1).contains("width and height"));
        assert!(bad([0.0, f64::NAN, 1.0, 5.0], 0.5, 1).contains("finite"));
        assert!(bad([0.0, 0.0, 1.0, 5.0], f64::NAN, 1).contains("score"));
        assert!(bad([0.0, 0.0, 1.0, 5.0], 0.5, 7).contains("image_id 7"));
    }
}
