//! Sparse space-time affinity: from each cell of a target frame to its most similar cells in a
//! few memory frames, searched in a local window (the label-propagation step of CRW / DINO video
//! propagation). Computed once per frame and shared by every track; propagating one track's
//! labels is then a sparse mat-vec with `k` terms per cell.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::features::FrameFeatures;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct AffinityParams {
    /// Search window half-size in cells (a cell is 8 analysis pixels).
    pub radius: usize,
    /// Memory cells kept per target cell.
    pub top_k: usize,
    /// Softmax temperature on cosine similarity.
    pub temperature: f32,
}

impl Default for AffinityParams {
    fn default() -> Self {
        Self {
            radius: 8,
            top_k: 10,
            temperature: 0.05,
        }
    }
}

/// Row-stochastic sparse transition from target cells to memory cells.
#[derive(Clone, Debug)]
pub struct Affinity {
    pub cells: usize,
    pub k: usize,
    /// Memory frames, in the order of the slots that `src` refers to.
    pub slots: usize,
    /// `slot * cells + cell` of each kept neighbour, `k` per target cell, most similar first;
    /// `u32::MAX` where fewer than `k` candidates existed.
    pub src: Vec<u32>,
    /// Cosine similarity of each kept neighbour.
    pub sim: Vec<f32>,
    /// Softmax weight of each kept neighbour (each row sums to 1).
    pub weight: Vec<f32>,
}

pub const NONE: u32 = u32::MAX;

impl Affinity {
    /// Top-`k` neighbours of every cell of `target` among the cells of `memory` within
    /// `radius` cells (same grid position ± radius), with softmax weights.
    pub fn local(target: &FrameFeatures, memory: &[&FrameFeatures], p: &AffinityParams) -> Self {
        let (gw, gh, dim) = (target.gw, target.gh, target.dim);
        let n = gw * gh;
        let k = p.top_k.max(1);
        let mut src = vec![NONE; n * k];
        let mut sim = vec![f32::NEG_INFINITY; n * k];
        let r = p.radius as isize;
        let win = 2 * p.radius + 1;
        let t_rows = RowMajor::target(target);
        let m_rows: Vec<RowMajor> = memory
            .iter()
            .map(|m| {
                debug_assert!(m.gw == gw && m.gh == gh && m.dim == dim);
                RowMajor::memory(m, p.radius)
            })
            .collect();
        src.par_chunks_mut(gw * k)
            .zip(sim.par_chunks_mut(gw * k))
            .enumerate()
            .for_each_init(
                || (vec![0f32; win * gw], vec![0f32; gw]),
                |(acc, thr), (y, (src_row, sim_row))| {
                    // Each target cell's k-th best similarity so far (`sim_row[x * k + k - 1]`),
                    // contiguous so candidates are screened 8 at a time.
                    thr.fill(f32::NEG_INFINITY);
                    for (slot, m) in m_rows.iter().enumerate() {
                        for dy in -r..=r {
                            let yy = y as isize + dy;
                            if yy < 0 || yy >= gh as isize {
                                continue;
                            }
                            let yy = yy as usize;
                            correlate_rows(
                                t_rows.row(y),
                                m.row(yy),
                                t_rows.width,
                                m.width,
                                gw,
                                win,
                                acc,
                            );
                            for (di, dx) in (-r..=r).enumerate() {
                                let (x0, x1) = valid_range(gw, dx);
                                let a = &acc[di * gw..(di + 1) * gw];
                                let mut x = x0;
                                while x < x1 {
                                    let mut hits = beats(&a[x..x1], &thr[x..x1]);
                                    // Set bits in ascending order: the same insertion order as
                                    // a plain loop over x, so the same top-k.
                                    while hits != 0 {
                                        let xi = x + hits.trailing_zeros() as usize;
                                        hits &= hits - 1;
                                        let row = &mut sim_row[xi * k..(xi + 1) * k];
                                        let cell = yy * gw + (xi as isize + dx) as usize;
                                        insert(
                                            row,
                                            &mut src_row[xi * k..(xi + 1) * k],
                                            a[xi],
                                            (slot * n + cell) as u32,
                                        );
                                        thr[xi] = row[k - 1];
                                    }
                                    x += 8;
                                }
                            }
                        }
                    }
                },
            );
        let weight = softmax_rows(&sim, k, p.temperature);
        Self {
            cells: n,
            k,
            slots: memory.len(),
            src,
            sim,
            weight,
        }
    }

    /// Labels of the target frame from the labels of the memory frames (`None` for a memory
    /// frame this track has no labels in: its neighbours are left out and the rest renormalised).
    pub fn propagate(&self, labels: &[Option<&[f32]>]) -> Vec<f32> {
        debug_assert_eq!(labels.len(), self.slots);
        let n = self.cells;
        let k = self.k;
        let all = labels.iter().all(Option::is_some);
        let mut out = vec![0f32; n];
        for (i, o) in out.iter_mut().enumerate() {
            let (mut acc, mut wsum) = (0f32, 0f32);
            for j in i * k..(i + 1) * k {
                let s = self.src[j];
                if s == NONE {
                    break;
                }
                let (slot, cell) = (s as usize / n, s as usize % n);
                if let Some(l) = labels[slot] {
                    acc += self.weight[j] * l[cell];
                    wsum += self.weight[j];
                }
            }
            *o = if all {
                acc
            } else if wsum > 1e-6 {
                acc / wsum
            } else {
                0.0
            };
        }
        out
    }

    /// Best similarity of each target cell to any memory cell (how well it is explained).
    pub fn best_similarity(&self) -> impl Iterator<Item = f32> + '_ {
        self.sim.chunks_exact(self.k).map(|r| r[0])
    }
}

/// `x` range where `x + dx` stays inside a row of `w` cells.
fn valid_range(w: usize, dx: isize) -> (usize, usize) {
    let x0 = (-dx).max(0) as usize;
    let x1 = (w as isize - dx.max(0)).max(x0 as isize) as usize;
    (x0, x1)
}

/// Lanes of the correlation kernel's accumulators (one AVX register).
const LANES: usize = 8;
/// Window offsets computed together, sharing each load of the target (6 accumulators of
/// [`LANES`] plus the operands fit the 16 vector registers of x86-64 and of AVX2).
const GROUP: usize = 6;

/// One frame's descriptors re-laid out for [`correlate_rows`]: per grid row, `dim` runs of
/// `width` cells (row-major by grid row, then channel), zero-padded — so one grid row is one
/// contiguous block and the kernel reads every offset of the window without bounds cases.
struct RowMajor {
    dim: usize,
    width: usize,
    data: Vec<f32>,
}

impl RowMajor {
    /// Target frame: rows padded on the right to a whole number of [`LANES`].
    fn target(f: &FrameFeatures) -> Self {
        Self::padded(f, 0, Self::target_width(f.gw))
    }

    fn target_width(gw: usize) -> usize {
        gw.div_ceil(LANES) * LANES
    }

    /// Memory frame: `radius` zero cells on the left, and on the right as many as the last lane
    /// block reaches at the last (group-rounded) window offset.
    fn memory(f: &FrameFeatures, radius: usize) -> Self {
        let offsets = (2 * radius + 1).div_ceil(GROUP) * GROUP;
        Self::padded(f, radius, Self::target_width(f.gw) + offsets - 1)
    }

    fn padded(f: &FrameFeatures, left: usize, width: usize) -> Self {
        let (gw, gh, dim) = (f.gw, f.gh, f.dim);
        let mut data = vec![0f32; gh * dim * width];
        for c in 0..dim {
            let plane = f.plane(c);
            for y in 0..gh {
                let o = (y * dim + c) * width + left;
                data[o..o + gw].copy_from_slice(&plane[y * gw..(y + 1) * gw]);
            }
        }
        Self { dim, width, data }
    }

    fn row(&self, y: usize) -> &[f32] {
        let len = self.dim * self.width;
        &self.data[y * len..(y + 1) * len]
    }
}

/// `acc[(dx + r) * w + x] = <target(y, x), memory(yy, x + dx)>` for every `dx` in `-r..=r`
/// (`win = 2r + 1` offsets), from one [`RowMajor`] row of each frame.
///
/// The accumulators of a block of [`LANES`] cells × [`GROUP`] offsets stay in registers over all
/// channels, so each multiply-add costs one load instead of a load and a store of an accumulator
/// (the former kernel ran along whole rows and was bound by that traffic). Channels are summed in
/// the same order, with a separate multiply and add, so the similarities are bit-identical to it.
fn correlate_rows(
    target: &[f32],
    memory: &[f32],
    t_width: usize,
    m_width: usize,
    w: usize,
    win: usize,
    acc: &mut [f32],
) {
    let dim = target.len() / t_width;
    assert!(
        t_width.is_multiple_of(LANES)
            && w <= t_width
            && target.len() == dim * t_width
            && memory.len() == dim * m_width
            && m_width + 1 >= t_width + win.div_ceil(GROUP) * GROUP
            && acc.len() >= win * w,
        "correlate_rows: inconsistent row layout"
    );
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx") {
        // SAFETY: AVX is present, and the assertion above keeps every load in bounds (see
        // `block_avx`).
        for_each_block(t_width, w, win, acc, |xb, g| unsafe {
            block_avx(target, memory, t_width, m_width, xb, g)
        });
        return;
    }
    correlate_generic(target, memory, t_width, m_width, w, win, acc);
}

/// Portable form of [`correlate_rows`] (what aarch64 runs).
fn correlate_generic(
    target: &[f32],
    memory: &[f32],
    t_width: usize,
    m_width: usize,
    w: usize,
    win: usize,
    acc: &mut [f32],
) {
    for_each_block(t_width, w, win, acc, |xb, g| {
        block_generic(target, memory, t_width, m_width, xb, g)
    });
}

/// Sums of one block: `[j][l]` is offset `g + j` at cell `xb + l`.
type Block = [[f32; LANES]; GROUP];

/// Every block of the row pair from `block(xb, g)`, written to `acc` (cells past `w` and
/// offsets past `win` are dropped).
fn for_each_block(
    t_width: usize,
    w: usize,
    win: usize,
    acc: &mut [f32],
    mut block: impl FnMut(usize, usize) -> Block,
) {
    for xb in (0..t_width).step_by(LANES) {
        let x1 = (xb + LANES).min(w);
        for g in (0..win).step_by(GROUP) {
            let sum = block(xb, g);
            for (j, s) in sum.iter().enumerate().take(win - g) {
                let d = g + j;
                acc[d * w + xb..d * w + x1].copy_from_slice(&s[..x1 - xb]);
            }
        }
    }
}

/// One block in plain Rust.
///
/// Left to itself, LLVM's SLP vectoriser turns the overlapping memory reads of an AVX build of
/// this loop into one load and a chain of shuffles, about 4× slower than unaligned loads; hence
/// [`block_avx`].
fn block_generic(
    target: &[f32],
    memory: &[f32],
    t_width: usize,
    m_width: usize,
    xb: usize,
    g: usize,
) -> Block {
    let dim = target.len() / t_width;
    let mut sum = [[0f32; LANES]; GROUP];
    for c in 0..dim {
        let t = &target[c * t_width + xb..][..LANES];
        let m = &memory[c * m_width + xb + g..][..LANES + GROUP - 1];
        for (j, s) in sum.iter_mut().enumerate() {
            for ((s, t), m) in s.iter_mut().zip(t).zip(&m[j..j + LANES]) {
                *s += t * m;
            }
        }
    }
    sum
}

/// [`block_generic`] with AVX unaligned loads: [`GROUP`] accumulators, one target load shared
/// by the group.
///
/// # Safety
/// AVX must be available, and the layout must satisfy the assertion in [`correlate_rows`]:
/// the highest memory index read is `(dim − 1)·m_width + (t_width − LANES) + (groups·GROUP −
/// GROUP) + (GROUP − 1) + (LANES − 1) = (dim − 1)·m_width + t_width + groups·GROUP − 2`, below
/// `dim·m_width`; the highest target index is `dim·t_width − 1`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
unsafe fn block_avx(
    target: &[f32],
    memory: &[f32],
    t_width: usize,
    m_width: usize,
    xb: usize,
    g: usize,
) -> Block {
    use std::arch::x86_64::*;
    let dim = target.len() / t_width;
    let mut sum = [_mm256_setzero_ps(); GROUP];
    let mut out = [[0f32; LANES]; GROUP];
    // SAFETY: in bounds by the function's contract; each `out[j]` holds LANES f32.
    unsafe {
        let tp = target.as_ptr().add(xb);
        let mp = memory.as_ptr().add(xb + g);
        for c in 0..dim {
            let t = _mm256_loadu_ps(tp.add(c * t_width));
            let m = mp.add(c * m_width);
            for (j, s) in sum.iter_mut().enumerate() {
                *s = _mm256_add_ps(*s, _mm256_mul_ps(t, _mm256_loadu_ps(m.add(j))));
            }
        }
        for (o, s) in out.iter_mut().zip(&sum) {
            _mm256_storeu_ps(o.as_mut_ptr(), *s);
        }
    }
    out
}

/// Bit `i` set where `a[i] > thr[i]`, for the first 8 (or fewer) values. Most candidates lose
/// to their cell's k-th best; a fixed 8-wide compare lets LLVM do them with one vector compare
/// and a mask instead of a branch per cell (the branchy scalar loop was a quarter of the fine
/// affinity's time).
#[inline(always)]
fn beats(a: &[f32], thr: &[f32]) -> u32 {
    match (a.first_chunk::<8>(), thr.first_chunk::<8>()) {
        (Some(a), Some(t)) => (0..8).fold(0, |m, i| m | (u32::from(a[i] > t[i]) << i)),
        _ => a
            .iter()
            .zip(thr)
            .take(8)
            .enumerate()
            .fold(0, |m, (i, (a, t))| m | (u32::from(a > t) << i)),
    }
}

/// Insert `(s, id)` into a row kept sorted by descending `s` (its last entry drops out).
#[inline]
fn insert(sims: &mut [f32], ids: &mut [u32], s: f32, id: u32) {
    let mut i = sims.len() - 1;
    while i > 0 && sims[i - 1] < s {
        sims[i] = sims[i - 1];
        ids[i] = ids[i - 1];
        i -= 1;
    }
    sims[i] = s;
    ids[i] = id;
}

/// Softmax over each row of `k` similarities at temperature `t` (−∞ entries get weight 0).
pub fn softmax_rows(sim: &[f32], k: usize, t: f32) -> Vec<f32> {
    let t = t.max(1e-4);
    let mut w = vec![0f32; sim.len()];
    for (row, out) in sim.chunks_exact(k).zip(w.chunks_exact_mut(k)) {
        let m = row[0];
        if !m.is_finite() {
            continue;
        }
        let mut z = 0f32;
        for (s, o) in row.iter().zip(out.iter_mut()) {
            if s.is_finite() {
                *o = ((s - m) / t).exp();
                z += *o;
            }
        }
        out.iter_mut().for_each(|o| *o /= z);
    }
    w
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Random unit vectors on a grid, deterministic.
    fn random_features(gw: usize, gh: usize, dim: usize, seed: u64) -> FrameFeatures {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let n = gw * gh;
        let mut data: Vec<f32> = (0..n * dim).map(|_| rng.random_range(-1.0..1.0)).collect();
        for i in 0..n {
            let norm: f32 = (0..dim)
                .map(|c| data[c * n + i].powi(2))
                .sum::<f32>()
                .sqrt();
            for c in 0..dim {
                data[c * n + i] /= norm;
            }
        }
        FrameFeatures {
            gw,
            gh,
            dim,
            data,
            analysis_size: (gw as u32 * 8, gh as u32 * 8),
        }
    }

    /// The frame shifted by (dx, dy) cells, wrapping around.
    fn shifted(f: &FrameFeatures, dx: usize, dy: usize) -> FrameFeatures {
        let mut g = f.clone();
        let n = f.cells();
        for c in 0..f.dim {
            for y in 0..f.gh {
                for x in 0..f.gw {
                    let (sx, sy) = ((x + f.gw - dx) % f.gw, (y + f.gh - dy) % f.gh);
                    g.data[c * n + y * f.gw + x] = f.data[c * n + sy * f.gw + sx];
                }
            }
        }
        g
    }

    #[test]
    fn matches_brute_force_top_k() {
        let a = random_features(11, 7, 6, 1);
        let b = random_features(11, 7, 6, 2);
        let c = random_features(11, 7, 6, 3);
        let p = AffinityParams {
            radius: 2,
            top_k: 4,
            temperature: 0.1,
        };
        let aff = Affinity::local(&a, &[&b, &c], &p);
        let n = a.cells();
        for y in 0..a.gh {
            for x in 0..a.gw {
                let i = y * a.gw + x;
                let va = a.vector(i);
                let mut cand: Vec<(f32, u32)> = Vec::new();
                for (slot, m) in [&b, &c].iter().enumerate() {
                    for yy in y.saturating_sub(2)..(y + 3).min(a.gh) {
                        for xx in x.saturating_sub(2)..(x + 3).min(a.gw) {
                            let j = yy * a.gw + xx;
                            let s: f32 = va.iter().zip(m.vector(j)).map(|(p, q)| p * q).sum();
                            cand.push((s, (slot * n + j) as u32));
                        }
                    }
                }
                cand.sort_by(|p, q| q.0.total_cmp(&p.0));
                for (r, &(want_sim, want_src)) in cand.iter().take(4).enumerate() {
                    let got = aff.sim[i * 4 + r];
                    assert!((got - want_sim).abs() < 1e-5, "cell {i} rank {r}");
                    assert_eq!(aff.src[i * 4 + r], want_src, "cell {i} rank {r}");
                }
                let ws: f32 = aff.weight[i * 4..i * 4 + 4].iter().sum();
                assert!((ws - 1.0).abs() < 1e-5);
            }
        }
    }

    /// Both correlation kernels give every window similarity, bit-identical to each other and
    /// to a plain channel-order dot product, on a grid that is not a whole number of lane
    /// blocks and a window of several offset groups.
    #[test]
    fn correlation_kernels_agree_with_dot_products() {
        let (gw, gh, dim, radius) = (13, 4, 7, 8);
        let a = random_features(gw, gh, dim, 11);
        let b = random_features(gw, gh, dim, 12);
        let (t, m) = (RowMajor::target(&a), RowMajor::memory(&b, radius));
        let win = 2 * radius + 1;
        let (y, yy) = (1, 2);
        let mut fast = vec![f32::NAN; win * gw];
        let mut generic = vec![f32::NAN; win * gw];
        correlate_rows(t.row(y), m.row(yy), t.width, m.width, gw, win, &mut fast);
        correlate_generic(t.row(y), m.row(yy), t.width, m.width, gw, win, &mut generic);
        for (d, dx) in (-(radius as isize)..=radius as isize).enumerate() {
            for x in 0..gw {
                let xx = x as isize + dx;
                let want = if (0..gw as isize).contains(&xx) {
                    let (i, j) = (y * gw + x, yy * gw + xx as usize);
                    let mut s = 0f32;
                    for c in 0..dim {
                        s += a.plane(c)[i] * b.plane(c)[j];
                    }
                    s
                } else {
                    0.0
                };
                assert_eq!(fast[d * gw + x].to_bits(), want.to_bits(), "dx {dx} x {x}");
                assert_eq!(
                    generic[d * gw + x].to_bits(),
                    want.to_bits(),
                    "dx {dx} x {x}"
                );
            }
        }
    }

    #[test]
    fn propagation_follows_a_shift() {
        let a = random_features(20, 12, 16, 7);
        let b = shifted(&a, 2, 1);
        // A label blob in frame a moves with the content to frame b.
        let mut la = vec![0f32; a.cells()];
        for y in 3..6 {
            for x in 4..8 {
                la[y * a.gw + x] = 1.0;
            }
        }
        let aff = Affinity::local(&b, &[&a], &AffinityParams::default());
        let lb = aff.propagate(&[Some(&la)]);
        // Cells in the first 2 columns / first row wrapped in from the far side: their source
        // lies outside the search window, so nothing is expected of them.
        for y in 1..a.gh {
            for x in 2..a.gw {
                let want = if (4..7).contains(&y) && (6..10).contains(&x) {
                    1.0
                } else {
                    0.0
                };
                assert!((lb[y * a.gw + x] - want).abs() < 0.05, "({x}, {y})");
            }
        }
        // A memory frame without labels is left out, the rest renormalised.
        let aff2 = Affinity::local(&b, &[&a, &b], &AffinityParams::default());
        let lb2 = aff2.propagate(&[Some(&la), None]);
        assert!(lb2[4 * a.gw + 7] > 0.95);
    }
}
