//! One pass over the video (forwards or backwards) carrying every seed's labels along.
//!
//! Per frame the shared [`Affinity`] to the memory (the most recent frames plus a few seed frames
//! as anchors) is computed once; each track then costs one sparse mat-vec, a threshold and the
//! mask encoding. A track whose mask collapses is *lost* (nothing is reported) until its seed
//! object is found again by matching the seed frame's object and background descriptors.

use std::collections::{HashMap, VecDeque};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Result, ensure};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::TrackPoint;
use super::affinity::{Affinity, AffinityParams};
use super::appearance::Appearance;
use super::features::FrameFeatures;
use super::labels::{Grid, pool2, unpool2};
use crate::primitives::{BBox, Mask};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PropagationParams {
    pub affinity: AffinityParams,
    /// Recent frames in memory.
    pub recent: usize,
    /// Distinct seed frames kept in memory as drift anchors (their tracks see the exact seed
    /// labels there); the most recent ones win when there are more.
    pub max_anchors: usize,
    /// Soft label above which a pixel belongs to the object. 0.3 rather than 0.5: thin parts
    /// (wheels, rods, handles) propagate at intermediate values and are cut at 0.5, so boxes
    /// shrink to the object's core and the track is lost early; DAVIS J&F drops from 0.90 to
    /// 0.83 (blobby objects bleed a little), synthetic demonstrations gain (see `docs/sodc`).
    pub threshold: f32,
    /// Lost when the mask area falls below this share of its running size.
    pub lost_area: f32,
    /// Look for a lost object again every this many frames (0: never).
    pub reacquire_every: usize,
    /// Re-acquisition accepts a region whose size is within this factor of the seed's.
    pub reacquire_size_factor: f32,
    /// Also look for a lost object by how it looked in the last frame before it was lost. An
    /// object is often lost as the hand puts it down and lets go: turned and lying in a new
    /// pose, it looks like its last held frame, no longer like the seed the grasp was seen in.
    /// The size window stays the seed's (widened up to that frame's size): the last frame's
    /// mask is often a sliver, and a window around it accepts slivers of the object.
    pub reacquire_last_seen: bool,
    /// Accept a re-acquired region only when the next attempt finds it again in the same place
    /// (cell boxes overlapping by IoU ≥ 0.5). A lost object is found again where it rests; a
    /// false match on a moving arm or hand, which looks like the fingers in the seed mask,
    /// has moved on by the next attempt.
    pub reacquire_confirm: bool,
    /// Memory labels are sharpened towards 0/1 by this power on the odds (1: kept soft).
    pub sharpen: f32,
    /// Search radius, in coarse (2×2-pooled) cells, of the wide search a track falls back on
    /// when its mask shrinks suddenly: an object moved further than `affinity.radius` in one
    /// frame, as a hand lifting or putting one down does at 10 fps (0: no wide search).
    pub coarse_radius: usize,
    /// The wide search runs when the mask falls below this share of its running size.
    pub coarse_trigger: f32,
    /// Every this many carried frames, the frame joins the memory as a keyframe, with each
    /// track's labels there (0: none). The recent frames alone forget an object within
    /// `recent` frames of a hand passing over it; a keyframe from before remembers it, as the
    /// memory of STM-style trackers does.
    pub keyframe_every: usize,
    /// Keyframes kept in memory (the newest).
    pub max_keyframes: usize,
}

impl Default for PropagationParams {
    fn default() -> Self {
        Self {
            affinity: AffinityParams::default(),
            recent: 3,
            max_anchors: 2,
            threshold: 0.3,
            lost_area: 0.15,
            reacquire_every: 3,
            reacquire_size_factor: 3.0,
            // Both off: on 10 synthetic demonstrations (oracle seeds) together they raised the
            // demo seed 1 dataset's recall 0.668 → 0.849, mean recall 0.783 → 0.800 and mean
            // precision 0.836 → 0.832, but split an object on freeform/1 (docs/sodc/tracking.md).
            reacquire_last_seen: false,
            reacquire_confirm: false,
            sharpen: 1.0,
            coarse_radius: 8,
            coarse_trigger: 0.5,
            // Every 10th frame, one kept: on 8 synthetic demonstrations (4 of them not used to
            // choose it) mean dataset P 0.796 → 0.840, R 0.797 → 0.839; DAVIS J&F unchanged
            // (0.832). Every 5 (2 kept) and every 15 (1 kept) were worse (docs/sodc/tracking.md).
            keyframe_every: 10,
            max_keyframes: 1,
        }
    }
}

/// A seed handed to a pass: its mask at the output size on frame `frame`.
#[derive(Clone, Debug)]
pub struct PassSeed {
    pub frame: u32,
    pub mask: Mask,
    pub score: f32,
}

/// Where the time of a pass went (milliseconds, summed over frames / track-frames).
#[derive(Clone, Debug, Default, Serialize)]
pub struct PassTimings {
    pub frames: usize,
    pub track_frames: usize,
    pub features_ms: f64,
    pub affinity_ms: f64,
    pub propagate_ms: f64,
    pub output_ms: f64,
    pub reacquire_ms: f64,
    pub reacquisitions: usize,
    /// Frames that needed the wide search, its time, and the tracks it carried across a jump.
    pub coarse_frames: usize,
    pub coarse_ms: f64,
    pub coarse_rescues: usize,
}

impl PassTimings {
    pub fn add(&mut self, o: &PassTimings) {
        self.frames += o.frames;
        self.track_frames += o.track_frames;
        self.features_ms += o.features_ms;
        self.affinity_ms += o.affinity_ms;
        self.propagate_ms += o.propagate_ms;
        self.output_ms += o.output_ms;
        self.reacquire_ms += o.reacquire_ms;
        self.reacquisitions += o.reacquisitions;
        self.coarse_frames += o.coarse_frames;
        self.coarse_ms += o.coarse_ms;
        self.coarse_rescues += o.coarse_rescues;
    }
}

struct Active {
    seed: usize,
    seed_frame: u32,
    seed_labels: Arc<Vec<f32>>,
    /// Labels of the most recent frames, newest last.
    history: VecDeque<(u32, Arc<Vec<f32>>)>,
    /// Labels at the keyframes in memory, oldest first.
    keyframes: VecDeque<(u32, Arc<Vec<f32>>)>,
    /// Running mask size in cells.
    ref_area: f32,
    seed_area: f32,
    lost_for: usize,
    appearance: Option<Appearance>,
    /// The object in the last frame before it was lost, and its size there (cells).
    last_seen: Option<(Appearance, f32)>,
    /// Box, in cells, of the region the last re-acquisition attempt found, awaiting
    /// confirmation.
    pending: Option<BBox>,
    points: Vec<TrackPoint>,
}

/// Track every seed through `order` (frame numbers in pass order, e.g. descending for a backward
/// pass); a seed starts at its own frame and runs to the end of `order`. `features(frame)` gives
/// the descriptors of a frame (cached by the caller). Returns one point list per seed, in frame
/// order, starting with the seed mask itself.
pub fn run_pass(
    order: &[u32],
    seeds: &[PassSeed],
    features: &(dyn Fn(u32) -> Result<Arc<FrameFeatures>> + Sync),
    out_size: (u32, u32),
    p: &PropagationParams,
    on_frame: &(dyn Fn() + Sync),
) -> Result<(Vec<Vec<TrackPoint>>, PassTimings)> {
    let mut t = PassTimings::default();
    let pos: HashMap<u32, usize> = order.iter().enumerate().map(|(i, &f)| (f, i)).collect();
    let mut starts: Vec<Vec<usize>> = vec![Vec::new(); order.len()];
    for (i, s) in seeds.iter().enumerate() {
        let Some(&k) = pos.get(&s.frame) else {
            anyhow::bail!("seed {i}: frame {} is not in this pass", s.frame);
        };
        ensure!(
            s.mask.width() == out_size.0 && s.mask.height() == out_size.1,
            "seed {i}: mask is {}x{}, the video {}x{}",
            s.mask.width(),
            s.mask.height(),
            out_size.0,
            out_size.1
        );
        starts[k].push(i);
    }
    let mut active: Vec<Active> = Vec::new();
    let mut done: Vec<Option<Vec<TrackPoint>>> = vec![None; seeds.len()];
    let mut recent: VecDeque<(u32, Arc<FrameFeatures>)> = VecDeque::new();
    let mut anchors: VecDeque<(u32, Arc<FrameFeatures>)> = VecDeque::new();
    let mut keyframes: VecDeque<(u32, Arc<FrameFeatures>)> = VecDeque::new();
    let mut carried = 0usize;
    let mut grid: Option<Grid> = None;
    // Pooled descriptors for the wide search, kept while their frame is in memory: consecutive
    // jump frames share most of their memory.
    let mut pooled: HashMap<u32, Arc<FrameFeatures>> = HashMap::new();

    for (k, &frame) in order.iter().enumerate() {
        if active.is_empty() && starts[k].is_empty() {
            // Nothing to carry yet: skip the frame (no features needed).
            recent.clear();
            keyframes.clear();
            on_frame();
            continue;
        }
        let s0 = Instant::now();
        let f = features(frame)?;
        t.features_ms += ms(s0);
        let g = *grid.get_or_insert_with(|| Grid::new(f.gw, f.gh, f.analysis_size, out_size));
        ensure!(
            f.gw == g.gw && f.gh == g.gh,
            "frame {frame}: descriptor grid {}x{} differs from {}x{}",
            f.gw,
            f.gh,
            g.gw,
            g.gh
        );
        t.frames += 1;

        if !active.is_empty() {
            // Memory: anchors and keyframes not already among the recent frames, then the
            // recent frames.
            let mut mem: Vec<(u32, &FrameFeatures)> = Vec::new();
            for (a, x) in anchors.iter().chain(&keyframes) {
                if !recent.iter().any(|(r, _)| r == a) && !mem.iter().any(|(m, _)| m == a) {
                    mem.push((*a, x.as_ref()));
                }
            }
            mem.extend(recent.iter().map(|(r, x)| (*r, x.as_ref())));
            let frames: Vec<u32> = mem.iter().map(|(a, _)| *a).collect();
            let maps: Vec<&FrameFeatures> = mem.iter().map(|(_, x)| *x).collect();
            let s1 = Instant::now();
            let aff = Affinity::local(&f, &maps, &p.affinity);
            t.affinity_ms += ms(s1);
            let search = Search {
                fine: &aff,
                wide: None,
                frames: &frames,
                previous: recent.back().map(|(r, x)| (*r, x.as_ref())),
            };
            let mut step: Vec<StepTiming> = active
                .par_iter_mut()
                .map(|a| a.step(frame, &f, &search, &g, p))
                .collect::<Result<_>>()?;
            if step.iter().any(|s| s.needs_coarse) {
                // The wide search, once per frame for every track that asked for it; the others
                // have already finished their step.
                let s1 = Instant::now();
                pooled.retain(|fr, _| frames.contains(fr));
                let mut pool = |fr: u32, x: &FrameFeatures| {
                    pooled
                        .entry(fr)
                        .or_insert_with(|| Arc::new(x.pooled2()))
                        .clone()
                };
                let fc = pool(frame, &f);
                let mc: Vec<Arc<FrameFeatures>> = mem.iter().map(|(fr, x)| pool(*fr, x)).collect();
                let mc: Vec<&FrameFeatures> = mc.iter().map(|x| x.as_ref()).collect();
                let wide = AffinityParams {
                    radius: p.coarse_radius,
                    ..p.affinity.clone()
                };
                let caff = Affinity::local(&fc, &mc, &wide);
                let wide_search = Search {
                    wide: Some(&caff),
                    ..search
                };
                t.coarse_frames += 1;
                t.coarse_ms += ms(s1);
                let again: Vec<(usize, StepTiming)> = active
                    .par_iter_mut()
                    .enumerate()
                    .filter(|(i, _)| step[*i].needs_coarse)
                    .map(|(i, a)| Ok((i, a.step(frame, &f, &wide_search, &g, p)?)))
                    .collect::<Result<_>>()?;
                for (i, s) in again {
                    t.coarse_rescues += s.coarse_rescued as usize;
                    step[i] = s;
                }
            }
            for s in step {
                t.track_frames += 1;
                t.propagate_ms += s.propagate_ms;
                t.output_ms += s.output_ms;
                t.reacquire_ms += s.reacquire_ms;
                t.reacquisitions += s.reacquired as usize;
            }
        }

        for &i in &starts[k] {
            let s = &seeds[i];
            let labels = Arc::new(g.labels_from_mask(&s.mask));
            let area = labels.iter().filter(|&&v| v > p.threshold).count() as f32;
            let appearance = (p.reacquire_every > 0)
                .then(|| Appearance::from_seed(&f, &labels))
                .flatten();
            let mut points = Vec::new();
            if let Some(pt) = TrackPoint::from_mask(frame, &s.mask, s.score) {
                points.push(pt);
            }
            active.push(Active {
                seed: i,
                seed_frame: frame,
                seed_labels: labels.clone(),
                history: VecDeque::from([(frame, labels)]),
                keyframes: VecDeque::new(),
                ref_area: area.max(1.0),
                seed_area: area.max(1.0),
                lost_for: 0,
                appearance,
                last_seen: None,
                pending: None,
                points,
            });
        }
        if !starts[k].is_empty() && !anchors.iter().any(|(a, _)| *a == frame) {
            anchors.push_back((frame, f.clone()));
            while anchors.len() > p.max_anchors {
                anchors.pop_front();
            }
        }
        carried += 1;
        if p.keyframe_every > 0 && p.max_keyframes > 0 && carried.is_multiple_of(p.keyframe_every) {
            keyframes.push_back((frame, f.clone()));
            while keyframes.len() > p.max_keyframes {
                keyframes.pop_front();
            }
            for a in &mut active {
                if let Some((h, l)) = a.history.back().filter(|(h, _)| *h == frame) {
                    a.keyframes.push_back((*h, l.clone()));
                }
                while a.keyframes.len() > p.max_keyframes {
                    a.keyframes.pop_front();
                }
            }
        }
        recent.push_back((frame, f));
        while recent.len() > p.recent.max(1) {
            recent.pop_front();
        }
        for a in &mut active {
            while a.history.len() > p.recent.max(1) {
                a.history.pop_front();
            }
        }
        on_frame();
    }
    for a in active {
        let mut pts = a.points;
        pts.sort_by_key(|q| q.frame);
        done[a.seed] = Some(pts);
    }
    let out = done
        .into_iter()
        .map(|d| d.unwrap_or_default())
        .collect::<Vec<_>>();
    Ok((out, t))
}

/// One frame's affinities to the memory frames (`frames`, in slot order): the fine one, and the
/// wide one once some track has asked for it.
#[derive(Clone, Copy)]
struct Search<'a> {
    fine: &'a Affinity,
    wide: Option<&'a Affinity>,
    frames: &'a [u32],
    /// The frame carried just before this one.
    previous: Option<(u32, &'a FrameFeatures)>,
}

#[derive(Default)]
struct StepTiming {
    propagate_ms: f64,
    output_ms: f64,
    reacquire_ms: f64,
    reacquired: bool,
    /// The step stopped before changing anything: it needs the wide search.
    needs_coarse: bool,
    coarse_rescued: bool,
}

impl Active {
    fn step(
        &mut self,
        frame: u32,
        f: &FrameFeatures,
        search: &Search,
        g: &Grid,
        p: &PropagationParams,
    ) -> Result<StepTiming> {
        let mut st = StepTiming::default();
        let s0 = Instant::now();
        let Search {
            fine: aff,
            wide: coarse,
            frames: mem_frames,
            previous,
        } = *search;
        let slot_labels: Vec<Option<&[f32]>> = mem_frames
            .iter()
            .map(|&m| {
                if m == self.seed_frame {
                    Some(self.seed_labels.as_slice())
                } else {
                    self.history
                        .iter()
                        .chain(&self.keyframes)
                        .find(|(h, _)| *h == m)
                        .map(|(_, l)| l.as_slice())
                }
            })
            .collect();
        let mut labels = aff.propagate(&slot_labels);
        let mut area = labels.iter().filter(|&&v| v > p.threshold).count() as f32;
        if self.lost_for == 0 && p.coarse_radius > 0 && area < p.coarse_trigger * self.ref_area {
            let Some(caff) = coarse else {
                st.needs_coarse = true;
                return Ok(st);
            };
            let pooled: Vec<Option<Vec<f32>>> = slot_labels
                .iter()
                .map(|l| l.map(|l| pool2(l, g.gw, g.gh)))
                .collect();
            let pooled: Vec<Option<&[f32]>> = pooled.iter().map(|l| l.as_deref()).collect();
            let wide = unpool2(&caff.propagate(&pooled), g.gw, g.gh);
            let wide_area = wide.iter().filter(|&&v| v > p.threshold).count() as f32;
            if wide_area > area
                && wide_area >= p.lost_area * self.ref_area
                && wide_area <= p.reacquire_size_factor * self.ref_area
            {
                labels = wide;
                area = wide_area;
                st.coarse_rescued = true;
            }
        }
        st.propagate_ms = ms(s0);

        // A lost track may come back through its seed frame in memory (same place, same look).
        let mut found = if self.lost_for == 0 {
            area >= 1.0 && area >= p.lost_area * self.ref_area
        } else {
            area >= 1.0
                && area >= p.lost_area * self.seed_area
                && area <= p.reacquire_size_factor * self.seed_area
        };
        if !found {
            let s1 = Instant::now();
            if self.lost_for == 0 {
                self.last_seen = self.remember_last_seen(previous, p);
            }
            self.lost_for += 1;
            labels.iter_mut().for_each(|v| *v = 0.0);
            if p.reacquire_every > 0 && (self.lost_for - 1).is_multiple_of(p.reacquire_every) {
                let f_ = p.reacquire_size_factor;
                let seed = self
                    .appearance
                    .as_ref()
                    .map(|app| (app, self.seed_area / f_, self.seed_area * f_));
                let last = self
                    .last_seen
                    .as_ref()
                    .map(|(app, area)| (app, self.seed_area / f_, self.seed_area.max(*area) * f_));
                let hit = seed
                    .into_iter()
                    .chain(last)
                    .find_map(|(app, lo, hi)| app.find(f, lo, hi));
                let at = hit
                    .as_ref()
                    .filter(|_| p.reacquire_confirm)
                    .and_then(|l| g.support(l, 0.5))
                    .map(|(c0, r0, c1, r1)| BBox::new(c0 as f32, r0 as f32, c1 as f32, r1 as f32));
                let confirmed = !p.reacquire_confirm
                    || matches!((self.pending, at), (Some(a), Some(b)) if a.iou(&b) >= 0.5);
                self.pending = at;
                if let Some(l) = hit.filter(|_| confirmed) {
                    labels = l;
                    found = true;
                    st.reacquired = true;
                }
            }
            st.reacquire_ms = ms(s1);
        }
        if found {
            let s2 = Instant::now();
            let area = labels.iter().filter(|&&v| v > p.threshold).count() as f32;
            let mask = g.mask_from_labels(&labels, p.threshold);
            let (sum, n) = labels
                .iter()
                .filter(|&&v| v > p.threshold)
                .fold((0f32, 0usize), |(s, n), &v| (s + v, n + 1));
            let confidence = if n == 0 { 0.0 } else { sum / n as f32 };
            if let Some(pt) = TrackPoint::from_mask(frame, &mask, confidence) {
                self.points.push(pt);
                self.lost_for = 0;
                self.pending = None;
                self.ref_area = 0.8 * self.ref_area + 0.2 * area.max(1.0);
            } else {
                self.lost_for = self.lost_for.max(1);
            }
            st.output_ms = ms(s2);
        }
        if p.sharpen != 1.0 {
            sharpen(&mut labels, p.sharpen);
        }
        self.history.push_back((frame, Arc::new(labels)));
        Ok(st)
    }

    /// The appearance of the object in the previous frame, where it was last found; `None` when
    /// that frame is the seed's own (the seed appearance already is that view).
    fn remember_last_seen(
        &self,
        previous: Option<(u32, &FrameFeatures)>,
        p: &PropagationParams,
    ) -> Option<(Appearance, f32)> {
        if !p.reacquire_last_seen || p.reacquire_every == 0 {
            return None;
        }
        let (pf, feats) = previous?;
        let (_, labels) = self
            .history
            .back()
            .filter(|(h, _)| *h == pf && pf != self.seed_frame)?;
        let area = labels.iter().filter(|&&v| v > p.threshold).count() as f32;
        // The object there is what the tracker called object: labels above its mask threshold.
        let app = Appearance::from_labels(feats, labels, p.threshold.max(f32::MIN_POSITIVE))?;
        Some((app, area.max(1.0)))
    }
}

/// Push probabilities towards 0/1: odds raised to the power `g`.
fn sharpen(labels: &mut [f32], g: f32) {
    for v in labels {
        let a = v.clamp(0.0, 1.0).powf(g);
        let b = (1.0 - v.clamp(0.0, 1.0)).powf(g);
        *v = if a + b > 0.0 { a / (a + b) } else { 0.0 };
    }
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn unit(rng: &mut rand_chacha::ChaCha8Rng, dim: usize) -> Vec<f32> {
        let v: Vec<f32> = (0..dim).map(|_| rng.random_range(-1.0..1.0)).collect();
        let n = v.iter().map(|a| a * a).sum::<f32>().sqrt();
        v.into_iter().map(|a| a / n).collect()
    }

    /// A static random-textured scene with a 4×4-cell textured object whose top-left cell is at
    /// each of `at` in turn (one frame each).
    fn scene(gw: usize, gh: usize, at: &[(usize, usize)]) -> Vec<FrameFeatures> {
        let dim = 12;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let bg: Vec<Vec<f32>> = (0..gw * gh).map(|_| unit(&mut rng, dim)).collect();
        let obj: Vec<Vec<f32>> = (0..16).map(|_| unit(&mut rng, dim)).collect();
        at.iter()
            .map(|&(ox, oy)| {
                FrameFeatures::from_cells(gw, gh, dim, |x, y| {
                    let inside = (ox..ox + 4).contains(&x) && (oy..oy + 4).contains(&y);
                    if inside {
                        obj[(y - oy) * 4 + x - ox].clone()
                    } else {
                        bg[y * gw + x].clone()
                    }
                })
            })
            .collect()
    }

    /// Like [`scene`], but in frames where `covered` is set a hand (cells of its own texture)
    /// lies over the object.
    fn covered_scene(gw: usize, gh: usize, at: &[((usize, usize), bool)]) -> Vec<FrameFeatures> {
        let dim = 12;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let hand: Vec<Vec<f32>> = (0..16).map(|_| unit(&mut rng, dim)).collect();
        let pos: Vec<(usize, usize)> = at.iter().map(|a| a.0).collect();
        let mut frames = scene(gw, gh, &pos);
        for (f, &((ox, oy), covered)) in frames.iter_mut().zip(at) {
            if covered {
                let src = f.clone();
                *f = FrameFeatures::from_cells(gw, gh, dim, |x, y| {
                    if (ox..ox + 4).contains(&x) && (oy..oy + 4).contains(&y) {
                        hand[(y - oy) * 4 + x - ox].clone()
                    } else {
                        (0..dim)
                            .map(|c| src.data[c * gw * gh + y * gw + x])
                            .collect()
                    }
                });
            }
        }
        frames
    }

    #[test]
    fn a_keyframe_brings_an_object_back_after_a_hand_covered_it() {
        // The object slides from cell (4, 4) to (20, 4) by frame 4 and rests there; a hand
        // covers it in frames 10–14 (longer than the 3 recent frames) and leaves. The seed
        // frame is 16 cells away, so only a keyframe from before the hand remembers it.
        let mut at: Vec<((usize, usize), bool)> = (0..5).map(|k| ((4 + 4 * k, 4), false)).collect();
        at.extend((5..18).map(|f| ((20, 4), (10..15).contains(&f))));
        let frames = covered_scene(40, 24, &at);
        let base = PropagationParams {
            coarse_radius: 0,
            reacquire_every: 0,
            keyframe_every: 0,
            ..PropagationParams::default()
        };
        let frames_of = |pts: &[TrackPoint]| pts.iter().map(|q| q.frame).collect::<Vec<_>>();
        let forgot = track(&frames, &base);
        assert_eq!(frames_of(&forgot), (0..10).collect::<Vec<_>>());
        let kept = track(
            &frames,
            &PropagationParams {
                keyframe_every: 8,
                max_keyframes: 1,
                ..base
            },
        );
        let after: Vec<&TrackPoint> = kept.iter().filter(|q| q.frame >= 15).collect();
        assert_eq!(after.len(), 3, "{:?}", frames_of(&kept));
        let want = BBox::new(160.0, 32.0, 192.0, 64.0);
        for q in after {
            assert!(q.bbox.iou(&want) > 0.6, "frame {}: {:?}", q.frame, q.bbox);
        }
    }

    fn track(frames: &[FrameFeatures], p: &PropagationParams) -> Vec<TrackPoint> {
        let (w, h) = (frames[0].gw as u32 * 8, frames[0].gh as u32 * 8);
        let seed = PassSeed {
            frame: 0,
            mask: Mask::from_box(w, h, &BBox::new(32.0, 32.0, 64.0, 64.0)),
            score: 1.0,
        };
        let order: Vec<u32> = (0..frames.len() as u32).collect();
        let get = |f: u32| Ok(Arc::new(frames[f as usize].clone()));
        let (mut pts, _) = run_pass(&order, &[seed], &get, (w, h), p, &|| {}).unwrap();
        pts.remove(0)
    }

    #[test]
    fn the_wide_search_carries_a_track_across_a_jump() {
        // Frames 0–1 at cell (4, 4), then 12 cells to the right: past the fine search's reach
        // (8 cells), within the wide one's (8 coarse cells = 16 cells).
        let frames = scene(40, 24, &[(4, 4), (4, 4), (16, 4), (16, 4), (16, 4)]);
        let narrow = PropagationParams {
            coarse_radius: 0,
            reacquire_every: 0,
            ..PropagationParams::default()
        };
        let lost = track(&frames, &narrow);
        assert_eq!(
            lost.iter().map(|q| q.frame).collect::<Vec<_>>(),
            [0, 1],
            "without the wide search the track ends at the jump"
        );
        let wide = PropagationParams {
            reacquire_every: 0,
            ..PropagationParams::default()
        };
        let carried = track(&frames, &wide);
        assert_eq!(
            carried.iter().map(|q| q.frame).collect::<Vec<_>>(),
            [0, 1, 2, 3, 4]
        );
        let want = BBox::new(128.0, 32.0, 160.0, 64.0);
        for q in &carried[2..] {
            assert!(q.bbox.iou(&want) > 0.6, "frame {}: {:?}", q.frame, q.bbox);
        }
    }

    /// One frame's painted textures: each `(top-left cell, 4×4 texture)`.
    type Painting<'a> = Vec<((usize, usize), &'a [Vec<f32>])>;

    /// A static random background with 4×4-cell textures painted on it.
    fn painted(gw: usize, gh: usize, frames: &[Painting]) -> Vec<FrameFeatures> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(21);
        let bg: Vec<Vec<f32>> = (0..gw * gh).map(|_| unit(&mut rng, 12)).collect();
        frames
            .iter()
            .map(|objs| {
                FrameFeatures::from_cells(gw, gh, 12, |x, y| {
                    for &((ox, oy), tex) in objs {
                        if (ox..ox + 4).contains(&x) && (oy..oy + 4).contains(&y) {
                            return tex[(y - oy) * 4 + x - ox].clone();
                        }
                    }
                    bg[y * gw + x].clone()
                })
            })
            .collect()
    }

    /// `a` turned into `b` by the share `t` (cell by cell, renormalised).
    fn blend(a: &[Vec<f32>], b: &[Vec<f32>], t: f32) -> Vec<Vec<f32>> {
        a.iter()
            .zip(b)
            .map(|(u, v)| {
                let w: Vec<f32> = u
                    .iter()
                    .zip(v)
                    .map(|(p, q)| (1.0 - t) * p + t * q)
                    .collect();
                let n = w.iter().map(|c| c * c).sum::<f32>().sqrt();
                w.into_iter().map(|c| c / n).collect()
            })
            .collect()
    }

    #[test]
    fn the_last_seen_look_finds_an_object_put_down_in_a_new_pose_and_a_passing_double_is_refused() {
        // The seed object (look A, at cell (4, 4)) turns into look B over frames 1–6, vanishes
        // in frames 7–9 and rests from frame 10 on at (28, 14): 24 cells away, past the wide
        // search, and no longer like its seed.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(22);
        let a: Vec<Vec<f32>> = (0..16).map(|_| unit(&mut rng, 12)).collect();
        let b: Vec<Vec<f32>> = (0..16).map(|_| unit(&mut rng, 12)).collect();
        let looks: Vec<Vec<Vec<f32>>> = (0..=6).map(|k| blend(&a, &b, k as f32 / 6.0)).collect();
        let mut spec: Vec<Painting> = looks.iter().map(|l| vec![((4, 4), l.as_slice())]).collect();
        spec.extend((7..10).map(|_| Vec::new()));
        spec.extend((10..18).map(|_| vec![((28, 14), b.as_slice())]));
        let frames = painted(40, 24, &spec);
        let frames_of = |pts: &[TrackPoint]| pts.iter().map(|q| q.frame).collect::<Vec<_>>();
        let base = PropagationParams {
            coarse_radius: 0,
            keyframe_every: 0,
            ..PropagationParams::default()
        };
        // Attempts run at frames 7, 10, 13, 16 (every 3rd lost frame).
        let seed_only = track(&frames, &base);
        assert_eq!(frames_of(&seed_only), (0..7).collect::<Vec<_>>());
        let last_seen = PropagationParams {
            reacquire_last_seen: true,
            ..base.clone()
        };
        let found = track(&frames, &last_seen);
        assert_eq!(
            frames_of(&found),
            [(0..7).collect::<Vec<_>>(), (10..18).collect()].concat()
        );
        let want = BBox::new(224.0, 112.0, 256.0, 144.0);
        for q in found.iter().filter(|q| q.frame >= 10) {
            assert!(q.bbox.iou(&want) > 0.6, "frame {}: {:?}", q.frame, q.bbox);
        }
        // With confirmation the region must be found twice in place: at 10, then 13.
        let confirmed = track(
            &frames,
            &PropagationParams {
                reacquire_confirm: true,
                ..last_seen.clone()
            },
        );
        assert_eq!(
            frames_of(&confirmed),
            [(0..7).collect::<Vec<_>>(), (13..18).collect()].concat()
        );

        // A double of the last look passes by instead (frame 10 at (20, 4), frame 13 at
        // (30, 16), gone after) and the object never comes back: without confirmation the
        // track takes the double, with it the track stays lost.
        let mut spec: Vec<Painting> = looks.iter().map(|l| vec![((4, 4), l.as_slice())]).collect();
        spec.extend((7..18).map(|f| match f {
            10 => vec![((20, 4), b.as_slice())],
            13 => vec![((30, 16), b.as_slice())],
            _ => Vec::new(),
        }));
        let frames = painted(40, 24, &spec);
        let fooled = track(&frames, &last_seen);
        assert!(
            fooled.iter().any(|q| q.frame == 10),
            "{:?}",
            frames_of(&fooled)
        );
        let refused = track(
            &frames,
            &PropagationParams {
                reacquire_confirm: true,
                ..last_seen
            },
        );
        assert_eq!(frames_of(&refused), (0..7).collect::<Vec<_>>());
    }

    #[test]
    fn the_wide_search_leaves_a_steady_track_alone() {
        // Small moves: the fine search follows, the wide one never runs, and both settings
        // give the same track.
        let frames = scene(40, 24, &[(4, 4), (5, 4), (6, 5), (7, 5)]);
        let on = track(&frames, &PropagationParams::default());
        let off = track(
            &frames,
            &PropagationParams {
                coarse_radius: 0,
                ..PropagationParams::default()
            },
        );
        assert_eq!(on.len(), 4);
        for (a, b) in on.iter().zip(&off) {
            assert_eq!((a.frame, a.bbox), (b.frame, b.bbox));
        }
        assert!(
            on[3].bbox.iou(&BBox::new(56.0, 40.0, 88.0, 72.0)) > 0.6,
            "{:?}",
            on[3].bbox
        );
    }
}
