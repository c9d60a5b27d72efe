//! Re-acquisition: find a lost object again by what it looked like in its seed frame.
//!
//! The seed frame's descriptors inside the mask (object) and outside it (scene) form a nearest-
//! neighbour classifier. Only lost tracks run it, every few frames, over the whole frame: it is a
//! dense product (prototypes × cells), done with `matrixmultiply`'s SGEMM.

use super::features::FrameFeatures;

/// Object and scene prototypes from one seed.
#[derive(Clone, Debug)]
pub struct Appearance {
    dim: usize,
    /// Prototype vectors, row-major `[q][dim]`; the first `n_fg` are the object's.
    protos: Vec<f32>,
    n_fg: usize,
    /// Median similarity of an object cell to its nearest other object cell in the seed frame:
    /// what a true match looks like.
    self_sim: f32,
}

const MAX_FG: usize = 192;
const MAX_BG: usize = 384;
const KNN: usize = 7;
const TEMPERATURE: f32 = 0.05;
/// A region must match the object's prototypes this close to the seed's own self-similarity.
const SIM_MARGIN: f32 = 0.12;

impl Appearance {
    /// `None` when the seed covers no whole cell.
    pub fn from_seed(f: &FrameFeatures, labels: &[f32]) -> Option<Self> {
        Self::from_labels(f, labels, 0.5)
    }

    /// Like [`Self::from_seed`], from soft labels: the object is the cells at or above 0.75,
    /// or failing two of them, at or above `min_label`.
    pub fn from_labels(f: &FrameFeatures, labels: &[f32], min_label: f32) -> Option<Self> {
        let n = f.cells();
        let mut fg: Vec<usize> = (0..n).filter(|&i| labels[i] >= 0.75).collect();
        if fg.len() < 2 {
            fg = (0..n).filter(|&i| labels[i] >= min_label).collect();
        }
        if fg.len() < 2 {
            return None;
        }
        let bg: Vec<usize> = (0..n)
            .filter(|&i| labels[i] <= 0.05 && f.vector_norm2(i) > 0.5)
            .collect();
        let fg = spread(&fg, MAX_FG);
        let bg = spread(&bg, MAX_BG);
        let mut protos = Vec::with_capacity((fg.len() + bg.len()) * f.dim);
        for &i in fg.iter().chain(&bg) {
            protos.extend(f.vector(i));
        }
        let n_fg = fg.len();
        // Self-similarity: each object prototype against the others.
        let mut best = vec![f32::NEG_INFINITY; n_fg];
        for a in 0..n_fg {
            for b in 0..n_fg {
                if a != b {
                    let s = dot(
                        &protos[a * f.dim..(a + 1) * f.dim],
                        &protos[b * f.dim..(b + 1) * f.dim],
                    );
                    best[a] = best[a].max(s);
                }
            }
        }
        best.sort_by(f32::total_cmp);
        Some(Self {
            dim: f.dim,
            protos,
            n_fg,
            self_sim: best[n_fg / 2],
        })
    }

    fn q(&self) -> usize {
        self.protos.len() / self.dim
    }

    /// Soft labels of the best object-like region of `f` whose size (cells above 0.5) is within
    /// `[min_cells, max_cells]`, or `None`.
    pub fn find(&self, f: &FrameFeatures, min_cells: f32, max_cells: f32) -> Option<Vec<f32>> {
        let n = f.cells();
        let q = self.q();
        let mut sims = vec![0f32; q * n];
        // SAFETY: `protos` is q×dim row-major, `f.data` dim×n row-major, `sims` q×n row-major;
        // the strides and sizes below describe exactly these buffers.
        unsafe {
            matrixmultiply::sgemm(
                q,
                self.dim,
                n,
                1.0,
                self.protos.as_ptr(),
                self.dim as isize,
                1,
                f.data.as_ptr(),
                n as isize,
                1,
                0.0,
                sims.as_mut_ptr(),
                n as isize,
                1,
            );
        }
        let mut score = vec![0f32; n];
        let mut best_fg = vec![f32::NEG_INFINITY; n];
        let mut top = [(f32::NEG_INFINITY, false); KNN];
        for i in 0..n {
            top.iter_mut().for_each(|t| *t = (f32::NEG_INFINITY, false));
            for j in 0..q {
                let s = sims[j * n + i];
                if j < self.n_fg {
                    best_fg[i] = best_fg[i].max(s);
                }
                if s > top[KNN - 1].0 {
                    let mut r = KNN - 1;
                    while r > 0 && top[r - 1].0 < s {
                        top[r] = top[r - 1];
                        r -= 1;
                    }
                    top[r] = (s, j < self.n_fg);
                }
            }
            let m = top[0].0;
            let (mut z, mut on) = (0f32, 0f32);
            for &(s, is_fg) in &top {
                let w = ((s - m) / TEMPERATURE).exp();
                z += w;
                if is_fg {
                    on += w;
                }
            }
            score[i] = on / z;
        }
        let mut best: Option<(f32, Vec<usize>)> = None;
        for comp in components(&score, f.gw, f.gh, 0.5) {
            let size = comp.len() as f32;
            if size < min_cells.max(1.0) || size > max_cells {
                continue;
            }
            let sim = comp.iter().map(|&i| best_fg[i]).sum::<f32>() / size;
            if sim < self.self_sim - SIM_MARGIN {
                continue;
            }
            let mass: f32 = comp.iter().map(|&i| score[i]).sum();
            if best.as_ref().is_none_or(|(b, _)| mass > *b) {
                best = Some((mass, comp));
            }
        }
        let (_, comp) = best?;
        let mut labels = vec![0f32; n];
        for i in comp {
            labels[i] = score[i];
        }
        Some(labels)
    }
}

/// Up to `max` items spread evenly over `v` (deterministic).
fn spread(v: &[usize], max: usize) -> Vec<usize> {
    if v.len() <= max {
        return v.to_vec();
    }
    (0..max).map(|k| v[k * v.len() / max]).collect()
}

fn dot(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// 4-connected components of the cells above `thr`.
fn components(score: &[f32], gw: usize, gh: usize, thr: f32) -> Vec<Vec<usize>> {
    let mut seen = vec![false; score.len()];
    let mut out = Vec::new();
    for s in 0..score.len() {
        if seen[s] || score[s] <= thr {
            continue;
        }
        let mut comp = Vec::new();
        let mut stack = vec![s];
        seen[s] = true;
        while let Some(i) = stack.pop() {
            comp.push(i);
            let (x, y) = (i % gw, i / gw);
            let mut visit = |j: usize| {
                if !seen[j] && score[j] > thr {
                    seen[j] = true;
                    stack.push(j);
                }
            };
            if x > 0 {
                visit(i - 1);
            }
            if x + 1 < gw {
                visit(i + 1);
            }
            if y > 0 {
                visit(i - gw);
            }
            if y + 1 < gh {
                visit(i + gw);
            }
        }
        out.push(comp);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two textures: object cells share one direction (plus noise), scene cells another.
    fn scene(gw: usize, gh: usize, obj: (usize, usize, usize, usize), seed: u64) -> FrameFeatures {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let dim = 8;
        FrameFeatures::from_cells(gw, gh, dim, |x, y| {
            let inside = x >= obj.0 && x < obj.2 && y >= obj.1 && y < obj.3;
            let base = if inside { 0 } else { 1 + (x + y) % 3 };
            let mut v: Vec<f32> = (0..dim).map(|_| rng.random_range(-0.15..0.15)).collect();
            v[base] += 1.0;
            let norm = v.iter().map(|a| a * a).sum::<f32>().sqrt();
            v.into_iter().map(|a| a / norm).collect()
        })
    }

    #[test]
    fn finds_the_object_where_it_moved() {
        let (gw, gh) = (30, 20);
        let seed_frame = scene(gw, gh, (3, 3, 8, 7), 1);
        let mut labels = vec![0f32; gw * gh];
        for y in 3..7 {
            for x in 3..8 {
                labels[y * gw + x] = 1.0;
            }
        }
        let app = Appearance::from_seed(&seed_frame, &labels).unwrap();
        let later = scene(gw, gh, (20, 10, 25, 14), 2);
        let found = app.find(&later, 5.0, 60.0).unwrap();
        let on: Vec<usize> = (0..gw * gh).filter(|&i| found[i] > 0.5).collect();
        assert_eq!(on.len(), 20, "{on:?}");
        assert!(
            on.iter()
                .all(|&i| (20..25).contains(&(i % gw)) && (10..14).contains(&(i / gw)))
        );
        // Too small a size window: not found.
        assert!(app.find(&later, 30.0, 60.0).is_none());
        // The object absent: nothing object-like.
        let empty = scene(gw, gh, (0, 0, 0, 0), 3);
        assert!(app.find(&empty, 1.0, 60.0).is_none());
    }
}
