//! The demonstration script: which hand grasps which object when, and the per-frame poses of
//! every object and hand that follow from it.
//!
//! An episode is one pick-and-place: reach → close the hand → lift towards the camera → turn
//! the object twice (cycling through its held views) → carry to the destination → open →
//! retract. An object moves only while it is held: its pose is constant up to the frame its
//! lift starts and from the frame its carry ends, and both frames are inside the held interval.

use super::hand::{HandPose, Side};
use super::scene::{Family, ObjPose, Scene, ViewKey};

/// One pick-and-place by one hand.
#[derive(Clone, Debug)]
pub struct Episode {
    pub obj: usize,
    pub side: Side,
    /// First frame and length in frames (the window includes reach and retract).
    pub start: usize,
    pub len: usize,
    /// Where the object is shown to the camera, and how much larger it looks there.
    pub present: [f32; 2],
    pub present_scale: f32,
    /// Where it is put down (depth scale is taken from the scene) and the view it lands in.
    pub dest: [f32; 2],
    pub dest_view: ViewKey,
    /// +1 or −1: which way the object is turned.
    pub turn: f32,
}

/// Which image edge an arm comes in from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Edge {
    Bottom,
    Left,
    Right,
}

/// Fixed per-hand geometry.
#[derive(Clone, Copy, Debug)]
pub struct Rig {
    /// The shoulder's place when the person stands straight, outside the image.
    pub shoulder: [f32; 2],
    pub edge: Edge,
    /// Out of view, where the hand waits.
    pub rest: HandPose,
    /// Hand length (px) at depth scale 1.
    pub length: f32,
}

impl Rig {
    /// The shoulder when the hand is at `target`: the person shifts along the table edge
    /// towards it and leans in a little for far targets, so the arm keeps human proportions.
    pub fn shoulder_for(&self, target: [f32; 2]) -> [f32; 2] {
        let s = self.shoulder;
        let l = self.length;
        match self.edge {
            Edge::Bottom => {
                let far = ((s[1] - target[1]) / l - 2.5).clamp(0.0, 1.0);
                [s[0] + (target[0] - s[0]) * 0.55, s[1] - 0.45 * l * far]
            }
            Edge::Left | Edge::Right => {
                let sign = if self.edge == Edge::Left { 1.0 } else { -1.0 };
                let far = (((target[0] - s[0]) * sign) / l - 2.5).clamp(0.0, 1.0);
                [
                    s[0] + sign * 0.45 * l * far,
                    s[1] + (target[1] - s[1]) * 0.55,
                ]
            }
        }
    }
}

/// Per-frame state of the whole demonstration.
pub struct Timeline {
    pub frames: usize,
    /// `[frame][object]`
    pub poses: Vec<Vec<ObjPose>>,
    /// `[frame][object]`
    pub held: Vec<Vec<Option<Side>>>,
    /// `[frame][side]`; `None` while the hand waits out of view.
    pub hands: Vec<[Option<HandPose>; 2]>,
    /// `[frame][side]`: the object index in that hand.
    pub holding: Vec<[Option<usize>; 2]>,
}

impl Timeline {
    /// Nothing moves and no hand is in view (test scenes).
    pub fn still(scene: &Scene, frames: usize) -> Self {
        let poses: Vec<ObjPose> = scene.objects.iter().map(|o| o.rest).collect();
        let n = poses.len();
        Self {
            frames,
            poses: vec![poses; frames],
            held: vec![vec![None; n]; frames],
            hands: vec![[None, None]; frames],
            holding: vec![[None, None]; frames],
        }
    }
}

/// Phase boundaries within an episode window (frames from its start):
/// reach `b0..b1`, close `b1..b2`, lift `b2..b3`, turn `b3..b4`, carry `b4..b5`, open `b5..b6`,
/// retract `b6..b7`.
#[derive(Clone, Copy, Debug)]
pub struct Phases {
    pub b: [usize; 8],
}

/// Shortest episode the phases fit in.
pub const MIN_EPISODE_FRAMES: usize = 20;

impl Phases {
    pub fn new(len: usize) -> Self {
        const W: [f32; 7] = [0.17, 0.06, 0.11, 0.34, 0.16, 0.06, 0.10];
        const MIN: [usize; 7] = [2, 2, 1, 2, 1, 2, 1];
        let mut b = [0usize; 8];
        let mut cum = 0.0;
        for k in 0..7 {
            cum += W[k];
            b[k + 1] = ((cum * len as f32).round() as usize).max(b[k] + MIN[k]);
        }
        b[7] = len.max(b[6] + 1);
        Self { b }
    }

    /// Held frames (relative): from halfway through closing to halfway through opening.
    pub fn held(&self) -> (usize, usize) {
        let b = &self.b;
        (b[1] + (b[2] - b[1]).div_ceil(2), b[5] + (b[6] - b[5]) / 2)
    }
}

fn smooth(t: f32) -> f32 {
    let t = t.clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

fn lerp(a: f32, b: f32, t: f32) -> f32 {
    a + (b - a) * t
}

fn wrap(a: f32) -> f32 {
    let t = std::f32::consts::TAU;
    (a + std::f32::consts::PI).rem_euclid(t) - std::f32::consts::PI
}

fn lerp_angle(a: f32, b: f32, t: f32) -> f32 {
    a + wrap(b - a) * t
}

fn heading(from: [f32; 2], to: [f32; 2]) -> f32 {
    (to[1] - from[1]).atan2(to[0] - from[0])
}

fn rot(v: [f32; 2], a: f32) -> [f32; 2] {
    let (s, c) = a.sin_cos();
    [c * v[0] - s * v[1], s * v[0] + c * v[1]]
}

/// The hand's pose relative to the object it holds (object-local, per unit of object scale).
#[derive(Clone, Copy, Debug)]
struct Grip {
    off: [f32; 2],
    dir: f32,
    length: f32,
}

impl Grip {
    fn hand(&self, p: &ObjPose, grip: f32) -> HandPose {
        let o = rot(self.off, p.angle);
        HandPose {
            wrist: [p.pos[0] + o[0] * p.scale, p.pos[1] + o[1] * p.scale],
            dir: self.dir + p.angle,
            grip,
            length: self.length * p.scale,
            lift: 0.05 + 0.95 * p.lift,
        }
    }
}

/// Grasp an object at `p`: the hand comes from the shoulder's direction, knuckles at the near
/// edge, fingers over the near half of the object.
fn grasp(scene: &Scene, rig: &Rig, obj: usize, p: &ObjPose) -> Grip {
    let c = p.pos;
    let r = scene.radius(obj, p.scale);
    let a = heading(rig.shoulder_for(c), c);
    let l = rig.length * p.scale;
    let d = 0.6 * l + 0.55 * r;
    let wrist = [c[0] - a.cos() * d, c[1] - a.sin() * d];
    let off = rot(
        [(wrist[0] - c[0]) / p.scale, (wrist[1] - c[1]) / p.scale],
        -p.angle,
    );
    Grip {
        off,
        dir: wrist_dir(a - p.angle),
        length: rig.length,
    }
}

fn wrist_dir(a: f32) -> f32 {
    wrap(a)
}

/// Free hand motion from `a` to `b` with a slight arc and a rise in the middle.
fn move_hand(a: &HandPose, b: &HandPose, t: f32) -> HandPose {
    let s = smooth(t);
    let d = [b.wrist[0] - a.wrist[0], b.wrist[1] - a.wrist[1]];
    let dist = (d[0] * d[0] + d[1] * d[1]).sqrt();
    let perp = if dist > 1e-3 {
        [-d[1] / dist, d[0] / dist]
    } else {
        [0.0, 0.0]
    };
    let arc = (std::f32::consts::PI * s).sin() * 0.08 * dist;
    HandPose {
        wrist: [
            lerp(a.wrist[0], b.wrist[0], s) + perp[0] * arc,
            lerp(a.wrist[1], b.wrist[1], s) + perp[1] * arc,
        ],
        dir: lerp_angle(a.dir, b.dir, s),
        grip: lerp(a.grip, b.grip, s),
        length: lerp(a.length, b.length, s),
        lift: lerp(a.lift, b.lift, s) + 0.25 * (std::f32::consts::PI * s).sin(),
    }
}

/// Everything an episode needs at run time.
struct Plan {
    ep: Episode,
    ph: Phases,
    from_obj: ObjPose,
    dest_obj: ObjPose,
    present_obj: ObjPose,
    grip: Grip,
    hand_from: HandPose,
}

impl Plan {
    fn object(&self, tau: usize) -> ObjPose {
        let b = &self.ph.b;
        let p0 = &self.from_obj;
        let q = &self.present_obj;
        let d = &self.dest_obj;
        let theta0 = p0.view.angle();
        let frac = |a: usize, z: usize| (tau - a) as f32 / (z - a).max(1) as f32;
        if tau <= b[2] {
            *p0
        } else if tau < b[3] {
            let s = smooth(frac(b[2], b[3]));
            let dist = ((q.pos[0] - p0.pos[0]).powi(2) + (q.pos[1] - p0.pos[1]).powi(2)).sqrt();
            ObjPose {
                pos: [
                    lerp(p0.pos[0], q.pos[0], s),
                    lerp(p0.pos[1], q.pos[1], s) - (std::f32::consts::PI * s).sin() * 0.12 * dist,
                ],
                scale: lerp(p0.scale, q.scale, s),
                angle: lerp_angle(p0.angle, q.angle, s),
                view: if s < 0.5 {
                    p0.view
                } else {
                    ViewKey::nearest(Family::Held, theta0)
                },
                lift: s,
            }
        } else if tau < b[4] {
            let s = frac(b[3], b[4]);
            let e = smooth(s);
            let theta = theta0 + self.ep.turn * 2.0 * std::f32::consts::TAU * e;
            let r = q.scale * 4.0;
            ObjPose {
                pos: [
                    q.pos[0] + (std::f32::consts::TAU * s).sin() * r,
                    q.pos[1] - (std::f32::consts::TAU * s * 2.0).sin() * r * 0.5,
                ],
                scale: q.scale * (1.0 + 0.04 * (std::f32::consts::PI * s).sin()),
                angle: q.angle + 0.12 * (std::f32::consts::TAU * 1.5 * s).sin(),
                view: ViewKey::nearest(Family::Held, theta),
                lift: 1.0,
            }
        } else if tau < b[5] {
            let s = smooth(frac(b[4], b[5]));
            let start = ObjPose {
                angle: q.angle,
                ..*q
            };
            let dist =
                ((d.pos[0] - start.pos[0]).powi(2) + (d.pos[1] - start.pos[1]).powi(2)).sqrt();
            ObjPose {
                pos: [
                    lerp(start.pos[0], d.pos[0], s),
                    lerp(start.pos[1], d.pos[1], s)
                        - (std::f32::consts::PI * s).sin() * 0.08 * dist,
                ],
                scale: lerp(start.scale, d.scale, s),
                angle: lerp_angle(start.angle, d.angle, s),
                view: if s < 0.5 {
                    ViewKey::nearest(Family::Held, theta0)
                } else {
                    d.view
                },
                lift: 1.0 - s,
            }
        } else {
            *d
        }
    }

    fn hand(&self, tau: usize) -> HandPose {
        let b = &self.ph.b;
        let frac = |a: usize, z: usize| (tau as f32 - a as f32) / (z - a).max(1) as f32;
        let at_rest = self.grip.hand(&self.from_obj, 0.0);
        if tau < b[1] {
            let l = at_rest.length;
            let back = [at_rest.dir.cos() * 0.35 * l, at_rest.dir.sin() * 0.35 * l];
            let pre = HandPose {
                wrist: [at_rest.wrist[0] - back[0], at_rest.wrist[1] - back[1]],
                lift: 0.35,
                grip: 0.0,
                ..at_rest
            };
            let split = (b[1] as f32 * 0.65).max(1.0);
            let t = tau as f32;
            if t < split {
                move_hand(&self.hand_from, &pre, t / split)
            } else {
                move_hand(&pre, &at_rest, (t - split) / (b[1] as f32 - split).max(1.0))
            }
        } else if tau <= b[2] {
            HandPose {
                grip: frac(b[1], b[2]),
                ..at_rest
            }
        } else if tau < b[5] {
            self.grip.hand(&self.object(tau), 1.0)
        } else if tau < b[6] {
            self.grip.hand(&self.dest_obj, 1.0 - frac(b[5], b[6]))
        } else {
            move_hand(
                &self.grip.hand(&self.dest_obj, 0.0),
                &self.post(),
                frac(b[6], b[7]),
            )
        }
    }

    /// Where the hand ends: backed off above the placed object.
    fn post(&self) -> HandPose {
        let h = self.grip.hand(&self.dest_obj, 0.0);
        let l = h.length;
        HandPose {
            wrist: [
                h.wrist[0] - h.dir.cos() * 0.5 * l,
                h.wrist[1] - h.dir.sin() * 0.5 * l,
            ],
            lift: 0.45,
            grip: 0.0,
            ..h
        }
    }

    fn end(&self) -> usize {
        self.ep.start + self.ep.len
    }
}

enum Seg {
    Rest,
    Idle(HandPose),
    Move {
        t0: usize,
        t1: usize,
        a: HandPose,
        b: HandPose,
    },
    Episode(usize),
}

/// Turn episodes into per-frame poses. Episodes of one hand must not overlap in time, and an
/// object may be in several episodes (one at a time).
pub fn build(
    scene: &Scene,
    rigs: &[Rig; 2],
    episodes: &[Episode],
    frames: usize,
    fps: f64,
) -> Timeline {
    let n_obj = scene.objects.len();
    let mut order: Vec<usize> = (0..episodes.len()).collect();
    order.sort_by_key(|&k| (episodes[k].start, episodes[k].side.index()));

    // Object poses chain through their episodes in time order.
    let mut current: Vec<ObjPose> = scene.objects.iter().map(|o| o.rest).collect();
    let mut plans: Vec<Option<Plan>> = (0..episodes.len()).map(|_| None).collect();
    let mut hand_at: [HandPose; 2] = [rigs[0].rest, rigs[1].rest];
    let mut hand_free_from: [usize; 2] = [0, 0];
    let mut segs: [Vec<(usize, usize, Seg)>; 2] = [Vec::new(), Vec::new()];
    let go_rest_after = (1.2 * fps).round() as usize;
    let rest_time = (0.8 * fps).round().max(2.0) as usize;
    for &k in &order {
        let ep = &episodes[k];
        let s = ep.side.index();
        let rig = &rigs[s];
        let p0 = current[ep.obj];
        let grip = grasp(scene, rig, ep.obj, &p0);
        let a0 = heading(rig.shoulder_for(p0.pos), p0.pos);
        let q = ObjPose {
            pos: ep.present,
            scale: ep.present_scale,
            angle: wrap(p0.angle + wrap(heading(rig.shoulder_for(ep.present), ep.present) - a0)),
            view: ViewKey::nearest(Family::Held, p0.view.angle()),
            lift: 1.0,
        };
        let dscale = scene.depth_scale(ep.dest[1]);
        let d = ObjPose {
            pos: ep.dest,
            scale: dscale,
            angle: wrap(p0.angle + wrap(heading(rig.shoulder_for(ep.dest), ep.dest) - a0)),
            view: ep.dest_view,
            lift: 0.0,
        };
        // How the hand gets to the start of this episode.
        let gap = ep.start.saturating_sub(hand_free_from[s]);
        let from = if hand_at[s] == rig.rest || gap <= go_rest_after {
            if gap > 0 {
                let seg = if hand_at[s] == rig.rest {
                    Seg::Rest
                } else {
                    Seg::Idle(hand_at[s])
                };
                segs[s].push((hand_free_from[s], ep.start, seg));
            }
            hand_at[s]
        } else {
            let t1 = hand_free_from[s] + rest_time.min(gap);
            segs[s].push((
                hand_free_from[s],
                t1,
                Seg::Move {
                    t0: hand_free_from[s],
                    t1,
                    a: hand_at[s],
                    b: rig.rest,
                },
            ));
            if t1 < ep.start {
                segs[s].push((t1, ep.start, Seg::Rest));
            }
            rig.rest
        };
        let plan = Plan {
            ep: ep.clone(),
            ph: Phases::new(ep.len),
            from_obj: p0,
            dest_obj: d,
            present_obj: q,
            grip,
            hand_from: from,
        };
        segs[s].push((ep.start, plan.end(), Seg::Episode(k)));
        hand_at[s] = plan.post();
        hand_free_from[s] = plan.end();
        current[ep.obj] = d;
        plans[k] = Some(plan);
    }
    for s in 0..2 {
        let t0 = hand_free_from[s];
        if t0 < frames && hand_at[s] != rigs[s].rest {
            let t1 = (t0 + rest_time).min(frames);
            segs[s].push((
                t0,
                t1,
                Seg::Move {
                    t0,
                    t1: t0 + rest_time,
                    a: hand_at[s],
                    b: rigs[s].rest,
                },
            ));
            segs[s].push((t1, frames, Seg::Rest));
        } else if t0 < frames {
            segs[s].push((t0, frames, Seg::Rest));
        }
    }

    // Per-object episode lists, for evaluating object poses.
    let mut by_obj: Vec<Vec<usize>> = vec![Vec::new(); n_obj];
    for &k in &order {
        by_obj[episodes[k].obj].push(k);
    }

    let mut tl = Timeline {
        frames,
        poses: Vec::with_capacity(frames),
        held: Vec::with_capacity(frames),
        hands: Vec::with_capacity(frames),
        holding: Vec::with_capacity(frames),
    };
    for t in 0..frames {
        let mut poses = Vec::with_capacity(n_obj);
        let mut held = vec![None; n_obj];
        let mut holding = [None, None];
        for (o, eps) in by_obj.iter().enumerate() {
            let mut pose = scene.objects[o].rest;
            for &k in eps {
                let Some(pl) = &plans[k] else { continue };
                if t < pl.ep.start {
                    break;
                }
                pose = pl.object((t - pl.ep.start).min(pl.ep.len));
                let (h0, h1) = pl.ph.held();
                let tau = t - pl.ep.start;
                if (h0..=h1).contains(&tau) {
                    held[o] = Some(pl.ep.side);
                    holding[pl.ep.side.index()] = Some(o);
                }
            }
            poses.push(pose);
        }
        let mut hands = [None, None];
        for (s, list) in segs.iter().enumerate() {
            for (a, b, seg) in list {
                if !(*a..*b).contains(&t) {
                    continue;
                }
                hands[s] = match seg {
                    Seg::Rest => None,
                    Seg::Idle(p) => Some(*p),
                    Seg::Move { t0, t1, a, b } => {
                        Some(move_hand(a, b, (t - t0) as f32 / (t1 - t0).max(1) as f32))
                    }
                    Seg::Episode(k) => plans[*k].as_ref().map(|pl| pl.hand(t - pl.ep.start)),
                };
                break;
            }
        }
        tl.poses.push(poses);
        tl.held.push(held);
        tl.hands.push(hands);
        tl.holding.push(holding);
    }
    tl
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn phases_cover_the_window_and_hold_through_motion() {
        for len in [MIN_EPISODE_FRAMES, 25, 37, 80, 300] {
            let p = Phases::new(len);
            assert_eq!(p.b[0], 0);
            assert_eq!(p.b[7], len, "len {len}: {:?}", p.b);
            assert!(p.b.windows(2).all(|w| w[0] < w[1]), "{:?}", p.b);
            let (h0, h1) = p.held();
            assert!(
                h0 <= p.b[2] && h1 >= p.b[5],
                "held {h0}..={h1} vs {:?}",
                p.b
            );
            assert!(h0 > p.b[1] || p.b[2] - p.b[1] == 1);
        }
    }

    #[test]
    fn angles_wrap() {
        assert!(
            (wrap(3.0 * std::f32::consts::PI) - std::f32::consts::PI).abs() < 1e-5
                || (wrap(3.0 * std::f32::consts::PI) + std::f32::consts::PI).abs() < 1e-5
        );
        assert!((lerp_angle(3.0, -3.0, 0.5).abs() - std::f32::consts::PI).abs() < 0.01);
    }
}
