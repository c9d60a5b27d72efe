//! Per-frame compositing and ground-truth extraction.
//!
//! Order: background window (table, trays, baked objects) → object shadows → objects on the table
//! (far to near) → hand shadows → per hand, far to near: arm, palm and thumb, the held object,
//! fingers → motion blur on moving hands → lighting drift and sensor noise. The ground truth is
//! read from the id buffer before blur and noise.

use image::RgbImage;
use rand::{Rng, SeedableRng};

use crate::primitives::{BBox, Rle};

use super::gt::{FrameGt, HandFrame, HeldBy, ObjectFrame};
use super::hand::{Appearance, HandPose, PosedHand, Side, pose_hand};
use super::noise::value;
use super::raster::Canvas;
use super::scene::{ObjPose, Scene, buffer_id};
use super::script::Rig;

/// Camera and sensor imperfections of one video.
#[derive(Clone, Debug)]
pub struct Effects {
    /// Standard deviation of the per-pixel noise (0..255 scale).
    pub noise_sigma: f32,
    /// Relative amplitude of the slow brightness / white-balance drift.
    pub drift: f32,
    pub base_gain: [f32; 3],
    pub motion_blur: bool,
    pub seed: u32,
}

impl Effects {
    pub fn random(r: &mut impl Rng) -> Self {
        let wb = r.random_range(-0.04..0.04f32);
        let g = r.random_range(0.92..1.06f32);
        Self {
            noise_sigma: r.random_range(1.8..4.0),
            drift: r.random_range(0.03..0.07),
            base_gain: [g * (1.0 + wb), g, g * (1.0 - wb)],
            motion_blur: true,
            seed: r.random(),
        }
    }

    /// None of them: for tests comparing pixels with masks.
    pub fn none() -> Self {
        Self {
            noise_sigma: 0.0,
            drift: 0.0,
            base_gain: [1.0; 3],
            motion_blur: false,
            seed: 0,
        }
    }

    fn gain(&self, t: usize) -> [f32; 3] {
        let x = t as f32 * 0.04;
        let d = |k: u32| (value(x, k as f32 * 3.7, self.seed ^ k) - 0.5) * 2.0 * self.drift;
        let common = d(1);
        [
            self.base_gain[0] * (1.0 + common + 0.3 * d(2)),
            self.base_gain[1] * (1.0 + common),
            self.base_gain[2] * (1.0 + common + 0.3 * d(3)),
        ]
    }
}

/// What is needed to draw frame `t`.
pub struct FrameInput<'a> {
    pub index: usize,
    pub timestamp: f64,
    pub poses: &'a [ObjPose],
    pub held: &'a [Option<Side>],
    pub hands: &'a [Option<HandPose>; 2],
    pub holding: &'a [Option<usize>; 2],
    /// Hands one frame earlier (motion blur).
    pub prev_hands: Option<&'a [Option<HandPose>; 2]>,
    /// Canvas position of the frame's top-left corner.
    pub cam: [f32; 2],
}

/// The demonstrator's fixed appearance and arm geometry, per side.
pub struct Actors {
    pub look: [Appearance; 2],
    pub rigs: [Rig; 2],
}

/// Reusable buffers for rendering frames of one size.
pub struct Renderer {
    pub cv: Canvas,
    tmp: Vec<[f32; 3]>,
    /// Motion blur: which region pixels belong to the moving group.
    member: Vec<bool>,
    /// `NOISE_LEN` normal samples, then their start again for one row's worth of values.
    noise: Vec<f32>,
    gain_row: Vec<f32>,
    count: Vec<u64>,
    bbox: Vec<[u32; 4]>,
    area: Vec<u64>,
}

const NOISE_LEN: usize = 1 << 14;

impl Renderer {
    pub fn new(w: u32, h: u32, noise_seed: u64) -> Self {
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(noise_seed);
        // Unit-variance normal samples by Box–Muller; scaled per video.
        let mut noise: Vec<f32> = (0..NOISE_LEN)
            .map(|_| {
                let u1: f32 = r.random_range(1e-7..1.0);
                let u2: f32 = r.random_range(0.0..1.0);
                (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
            })
            .collect();
        // Repeat the start past the end by one row's values, so a row starting at any offset
        // `o < NOISE_LEN` reads `noise[o..o + 3w]` without wrapping (see [`Renderer::finish`]).
        let wrap: Vec<f32> = noise.iter().copied().cycle().take(3 * w as usize).collect();
        noise.extend(wrap);
        Self {
            cv: Canvas::new(w, h, [0.0; 3]),
            tmp: Vec::new(),
            member: Vec::new(),
            noise,
            gain_row: Vec::new(),
            count: vec![0; 256],
            bbox: vec![[0; 4]; 256],
            area: Vec::new(),
        }
    }

    /// The id buffer of the last rendered frame.
    pub fn ids(&self) -> &[u8] {
        &self.cv.ids
    }

    /// Draw one frame and read its ground truth.
    pub fn render(
        &mut self,
        scene: &mut Scene,
        actors: Option<&Actors>,
        fx: &Effects,
        inp: &FrameInput,
    ) -> (RgbImage, FrameGt) {
        let cam = inp.cam;
        self.cv.copy_window(&scene.bg, cam[0] as i32, cam[1] as i32);
        let n = scene.objects.len();
        self.area.clear();
        self.area.resize(n, 0);
        for i in 0..n {
            if scene.objects[i].baked {
                self.area[i] = scene.baked_area(i, cam);
            }
        }

        let dynamic: Vec<usize> = (0..n)
            .filter(|&i| !scene.objects[i].baked && !scene.objects[i].hidden)
            .collect();
        for &i in &dynamic {
            scene.draw_shadow(&mut self.cv, i, &inp.poses[i], cam);
        }
        let mut table: Vec<usize> = dynamic
            .iter()
            .copied()
            .filter(|&i| inp.held[i].is_none())
            .collect();
        table.sort_by(|&a, &b| {
            inp.poses[a].pos[1]
                .total_cmp(&inp.poses[b].pos[1])
                .then(a.cmp(&b))
        });
        for &i in &table {
            self.area[i] = scene.draw(&mut self.cv, i, &inp.poses[i], cam);
        }

        let mut posed: Vec<PosedHand> = Vec::new();
        for side in [Side::Left, Side::Right] {
            if let (Some(p), Some(actors)) = (inp.hands[side.index()], actors) {
                let sh = actors.rigs[side.index()].shoulder_for(p.wrist);
                let mut p = p;
                p.wrist = [p.wrist[0] - cam[0], p.wrist[1] - cam[1]];
                posed.push(pose_hand(
                    side,
                    &p,
                    [sh[0] - cam[0], sh[1] - cam[1]],
                    &actors.look[side.index()],
                ));
            }
        }
        for h in &posed {
            h.draw_shadow(&mut self.cv, scene.light_offset);
        }
        posed.sort_by(|a, b| a.pose.wrist[1].total_cmp(&b.pose.wrist[1]));
        for h in &posed {
            let Some(actors) = actors else { break };
            let look = &actors.look[h.side.index()];
            h.draw_behind(&mut self.cv, look);
            if let Some(o) = inp.holding[h.side.index()]
                && !scene.objects[o].baked
            {
                self.area[o] = scene.draw(&mut self.cv, o, &inp.poses[o], cam);
            }
            h.draw_front(&mut self.cv, look);
        }
        // Held objects whose hand is not drawn (cannot happen in scripts, but stay correct).
        for &i in &dynamic {
            if inp.held[i].is_some() && inp.holding.iter().all(|h| *h != Some(i)) {
                self.area[i] = scene.draw(&mut self.cv, i, &inp.poses[i], cam);
            }
        }

        self.stats();
        let gt = self.frame_gt(scene, inp, &posed);

        if fx.motion_blur
            && let Some(prev) = inp.prev_hands
        {
            for h in &posed {
                let s = h.side.index();
                let (Some(now), Some(before)) = (inp.hands[s], prev[s]) else {
                    continue;
                };
                let v = [
                    now.wrist[0] - before.wrist[0],
                    now.wrist[1] - before.wrist[1],
                ];
                let (hid, aid) = h.side.ids();
                let obj = inp.holding[s].map(buffer_id);
                self.motion_blur([hid, aid, obj.unwrap_or(hid)], v, now.length);
            }
        }
        (self.finish(fx, inp.index), gt)
    }

    /// Pixel count and box per id value.
    fn stats(&mut self) {
        self.count.iter_mut().for_each(|c| *c = 0);
        self.bbox
            .iter_mut()
            .for_each(|b| *b = [u32::MAX, u32::MAX, 0, 0]);
        let w = self.cv.w as usize;
        for (y, row) in self.cv.ids.chunks_exact(w).enumerate() {
            for (x, &id) in row.iter().enumerate() {
                if id == 0 {
                    continue;
                }
                let k = id as usize;
                self.count[k] += 1;
                let b = &mut self.bbox[k];
                b[0] = b[0].min(x as u32);
                b[1] = b[1].min(y as u32);
                b[2] = b[2].max(x as u32);
                b[3] = b[3].max(y as u32);
            }
        }
    }

    fn bbox_of(&self, id: u8) -> Option<BBox> {
        let b = self.bbox[id as usize];
        (self.count[id as usize] > 0).then(|| {
            BBox::new(
                b[0] as f32,
                b[1] as f32,
                (b[2] + 1) as f32,
                (b[3] + 1) as f32,
            )
        })
    }

    /// COCO RLE of the pixels with `id`, scanning only the id's box.
    fn rle(&self, id: u8) -> Rle {
        let (w, h) = (self.cv.w as usize, self.cv.h as usize);
        let mut counts = Vec::new();
        if self.count[id as usize] == 0 {
            counts.push((w * h) as u32);
            return Rle {
                height: h as u32,
                width: w as u32,
                counts,
            };
        }
        let b = self.bbox[id as usize];
        let (x0, y0, x1, y1) = (b[0] as usize, b[1] as usize, b[2] as usize, b[3] as usize);
        let (mut cur, mut run) = (false, 0u32);
        let mut emit = |counts: &mut Vec<u32>, v: bool, k: u32| {
            if k == 0 {
                return;
            }
            if v == cur {
                run += k;
            } else {
                counts.push(run);
                run = k;
                cur = v;
            }
        };
        for x in 0..w {
            if x < x0 || x > x1 {
                emit(&mut counts, false, h as u32);
                continue;
            }
            emit(&mut counts, false, y0 as u32);
            for y in y0..=y1 {
                emit(&mut counts, self.cv.ids[y * w + x] == id, 1);
            }
            emit(&mut counts, false, (h - 1 - y1) as u32);
        }
        counts.push(run);
        Rle {
            height: h as u32,
            width: w as u32,
            counts,
        }
    }

    fn frame_gt(&self, scene: &Scene, inp: &FrameInput, posed: &[PosedHand]) -> FrameGt {
        let objects = (0..scene.objects.len())
            .map(|i| {
                let id = buffer_id(i);
                let visible = self.count[id as usize];
                let unocc = self.area[i].max(visible);
                let frac = if unocc == 0 {
                    0.0
                } else {
                    visible as f32 / unocc as f32
                };
                ObjectFrame {
                    id: scene.objects[i].info.id,
                    bbox: self.bbox_of(id),
                    mask: self.rle(id).to_coco(),
                    area: visible,
                    visible_fraction: (frac * 1e4).round() / 1e4,
                    held_by: HeldBy::from(inp.held[i]),
                }
            })
            .collect();
        let mut hands = Vec::new();
        for side in [Side::Left, Side::Right] {
            let Some(h) = posed.iter().find(|h| h.side == side) else {
                continue;
            };
            let (hid, aid) = side.ids();
            if self.count[hid as usize] + self.count[aid as usize] == 0 {
                continue;
            }
            hands.push(HandFrame {
                side,
                bbox: self.bbox_of(hid),
                mask: self.rle(hid).to_coco(),
                arm_mask: self.rle(aid).to_coco(),
                keypoints: h
                    .keypoints
                    .iter()
                    .map(|k| {
                        [
                            (k[0] * 100.0).round() / 100.0,
                            (k[1] * 100.0).round() / 100.0,
                        ]
                    })
                    .collect(),
                holding: inp.holding[side.index()].map(|o| scene.objects[o].info.id),
            });
        }
        FrameGt {
            index: inp.index,
            timestamp: inp.timestamp,
            objects,
            hands,
        }
    }

    /// Smear pixels of the moving `group` (and the background they pass over) along `v`, half
    /// the frame interval's travel: an exposure of half the frame time.
    fn motion_blur(&mut self, group: [u8; 3], v: [f32; 2], hand_len: f32) {
        let v = [v[0] * 0.5, v[1] * 0.5];
        let len = (v[0] * v[0] + v[1] * v[1]).sqrt();
        if len < 1.5 {
            return;
        }
        let (v, len) = if len > 14.0 {
            ([v[0] * 14.0 / len, v[1] * 14.0 / len], 14.0)
        } else {
            (v, len)
        };
        let taps = (len.ceil() as usize).clamp(2, 9);
        // Region: the hand and held object boxes, the forearm near the wrist, plus the smear.
        let mut bb = [u32::MAX, u32::MAX, 0u32, 0u32];
        for id in [group[0], group[2]] {
            if self.count[id as usize] > 0 {
                let b = self.bbox[id as usize];
                bb = [
                    bb[0].min(b[0]),
                    bb[1].min(b[1]),
                    bb[2].max(b[2]),
                    bb[3].max(b[3]),
                ];
            }
        }
        if bb[0] > bb[2] {
            return;
        }
        let pad = (len + 0.3 * hand_len) as i64;
        let (w, h) = (self.cv.w as i64, self.cv.h as i64);
        let x0 = (bb[0] as i64 - pad).max(0);
        let y0 = (bb[1] as i64 - pad).max(0);
        let x1 = (bb[2] as i64 + pad).min(w - 1);
        let y1 = (bb[3] as i64 + pad).min(h - 1);
        let rw = (x1 - x0 + 1) as usize;
        let rh = (y1 - y0 + 1) as usize;
        self.tmp.clear();
        for y in 0..rh {
            let s = (y0 as usize + y) * w as usize + x0 as usize;
            self.tmp.extend_from_slice(&self.cv.rgb[s..s + rw]);
        }
        let offs: Vec<(i64, i64)> = (0..taps)
            .map(|k| {
                let t = k as f32 / (taps - 1) as f32 - 0.5;
                ((v[0] * t).round() as i64, (v[1] * t).round() as i64)
            })
            .collect();
        // Membership of the moving group, per region pixel: a pixel is smeared only when a tap
        // lands on the group, which is most often not the case, so test that before summing.
        self.member.clear();
        for y in 0..rh {
            let s = (y0 as usize + y) * w as usize + x0 as usize;
            self.member
                .extend(self.cv.ids[s..s + rw].iter().map(|id| group.contains(id)));
        }
        let inv = 1.0 / taps as f32;
        let tap = |x: i64, y: i64, (dx, dy): (i64, i64)| {
            let sx = (x + dx).clamp(0, rw as i64 - 1);
            let sy = (y + dy).clamp(0, rh as i64 - 1);
            sy as usize * rw + sx as usize
        };
        for y in 0..rh as i64 {
            for x in 0..rw as i64 {
                if !offs.iter().any(|&o| self.member[tap(x, y, o)]) {
                    continue;
                }
                let mut acc = [0.0f32; 3];
                for &o in &offs {
                    let p = self.tmp[tap(x, y, o)];
                    acc[0] += p[0];
                    acc[1] += p[1];
                    acc[2] += p[2];
                }
                self.cv.rgb[((y0 + y) * w + x0 + x) as usize] =
                    [acc[0] * inv, acc[1] * inv, acc[2] * inv];
            }
        }
    }

    /// Lighting drift, sensor noise, quantisation.
    fn finish(&mut self, fx: &Effects, t: usize) -> RgbImage {
        let (w, h) = (self.cv.w as usize, self.cv.h as usize);
        let g = fx.gain(t);
        let sigma = fx.noise_sigma;
        // Row-long gain and noise windows, so the per-value loop is straight-line and
        // vectorises.
        self.gain_row.clear();
        self.gain_row.extend((0..w).flat_map(|_| g));
        let mut out = vec![0u8; w * h * 3];
        for y in 0..h {
            let off = (super::rng::mix64(((fx.seed as u64) << 32) ^ ((t as u64) << 16) ^ y as u64)
                as usize)
                & (NOISE_LEN - 1);
            let row = self.cv.rgb[y * w..(y + 1) * w].as_flattened();
            let noise = &self.noise[off..off + 3 * w];
            let dst = &mut out[y * w * 3..(y + 1) * w * 3];
            for (((d, &p), &gain), &n) in dst.iter_mut().zip(row).zip(&self.gain_row).zip(noise) {
                // Round half up and clamp, as a saturating `as u8` would (NaN → 0 both ways);
                // the explicit clamp and i32 cast vectorise, the saturating u8 cast does not.
                *d = (p * gain + n * sigma + 0.5).clamp(0.0, 255.0) as i32 as u8;
            }
        }
        RgbImage::from_raw(w as u32, h as u32, out)
            .unwrap_or_else(|| RgbImage::new(w as u32, h as u32))
    }
}
