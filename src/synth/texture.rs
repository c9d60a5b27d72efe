//! Table backgrounds: wood, cloth or laminate seen in perspective, an optional wall behind the
//! table, clutter (stains, scratches, papers, sticky notes, cables) and a lighting gradient.
//! Rendered once per video at canvas size; frames copy a window of it.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::noise::{fbm, lattice, value};
use super::raster::{Canvas, Shade, Shape, draw_shape, draw_shape_shadow};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Surface {
    Wood,
    Cloth,
    Laminate,
}

/// What the background generator decided, for layout.
#[derive(Clone, Copy, Debug)]
pub struct Table {
    pub surface: Surface,
    /// Canvas row of the table's far edge (0 when the table fills the view).
    pub horizon: f32,
}

fn mix(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

/// Perspective depth factor of a canvas row: 1 at the near (bottom) edge, smaller far away.
pub fn depth_scale(y: f32, horizon: f32, h: f32) -> f32 {
    let t = ((y - horizon) / (h - horizon).max(1.0)).clamp(0.0, 1.2);
    0.72 + 0.4 * t
}

pub fn table_background(w: u32, h: u32, r: &mut ChaCha8Rng) -> (Canvas, Table) {
    let surface = match r.random_range(0..3u32) {
        0 => Surface::Wood,
        1 => Surface::Cloth,
        _ => Surface::Laminate,
    };
    let horizon = if r.random_bool(0.55) {
        h as f32 * r.random_range(0.08..0.2)
    } else {
        0.0
    };
    let seed: u32 = r.random();
    let mut cv = Canvas::new(w, h, [0.0; 3]);
    let (wf, hf) = (w as f32, h as f32);

    let wood = [
        [150.0, 104.0, 64.0],
        [186.0, 140.0, 92.0],
        [110.0, 72.0, 44.0],
        [200.0, 168.0, 122.0],
    ][r.random_range(0..4)];
    let cloth_a = [
        [60.0, 82.0, 120.0],
        [140.0, 50.0, 50.0],
        [70.0, 110.0, 80.0],
        [150.0, 150.0, 146.0],
        [190.0, 180.0, 150.0],
    ][r.random_range(0..5)];
    let cloth_b = mix(cloth_a, [235.0, 232.0, 225.0], r.random_range(0.3..0.7));
    let checks = r.random_bool(0.5);
    let check = r.random_range(28.0..60.0f32);
    let lam = [
        [208.0, 206.0, 200.0],
        [170.0, 172.0, 168.0],
        [230.0, 224.0, 210.0],
        [120.0, 126.0, 130.0],
        [196.0, 186.0, 166.0],
    ][r.random_range(0..5)];
    let plank = r.random_range(70.0..130.0f32);
    let planks_vertical = r.random_bool(0.5);
    let wall = [
        [200.0, 196.0, 188.0],
        [170.0, 180.0, 186.0],
        [220.0, 214.0, 200.0],
        [120.0, 120.0, 126.0],
    ][r.random_range(0..4)];
    // Light: a soft spot somewhere above the table plus a vignette.
    let (lx, ly) = (r.random_range(0.2..0.8) * wf, r.random_range(0.0..0.5) * hf);
    let lit = r.random_range(0.18..0.32f32);

    for y in 0..h {
        let yf = y as f32 + 0.5;
        let k = depth_scale(yf, horizon, hf);
        // Texture coordinates shrink with distance: a crude but convincing perspective.
        let ty = if yf > horizon {
            (yf - horizon) / k + horizon
        } else {
            yf
        };
        for x in 0..w {
            let xf = x as f32 + 0.5;
            let tx = (xf - wf * 0.5) / k + wf * 0.5;
            let mut c = if yf < horizon - 3.0 {
                let n = fbm(xf * 0.01, yf * 0.01, 3, seed ^ 7);
                let g = 0.9 + 0.1 * (yf / horizon.max(1.0));
                [
                    wall[0] * g * (0.95 + 0.08 * n),
                    wall[1] * g * (0.95 + 0.08 * n),
                    wall[2] * g * (0.95 + 0.08 * n),
                ]
            } else if yf < horizon + 3.0 {
                // The table's far edge.
                mix(wood, [40.0, 34.0, 30.0], 0.6)
            } else {
                match surface {
                    Surface::Wood => {
                        let (a, b) = if planks_vertical { (tx, ty) } else { (ty, tx) };
                        let pi = (a / plank).floor();
                        let pv = lattice(pi as i32, 0, seed) - 0.5;
                        let warp = fbm(a * 0.02, b * 0.004, 3, seed ^ 11) * 18.0;
                        let grain = ((a + warp + pv * 40.0) * 0.45).sin() * 0.5 + 0.5;
                        let fine = value(a * 0.6, b * 0.05, seed ^ 13);
                        let seam = ((a / plank).fract() < 0.012 / k.max(0.5)) as i32 as f32;
                        let t = 0.85 + 0.12 * grain + 0.08 * fine + 0.12 * pv;
                        let base = [wood[0] * t, wood[1] * t, wood[2] * t];
                        mix(base, [40.0, 28.0, 20.0], seam * 0.7)
                    }
                    Surface::Cloth => {
                        let weave = ((tx * 2.3).sin() * (ty * 2.3).sin()) * 0.04;
                        let mott = fbm(tx * 0.02, ty * 0.02, 4, seed ^ 17) - 0.5;
                        let base = if checks {
                            let cx = ((tx / check).floor() as i64).rem_euclid(2);
                            let cy = ((ty / check).floor() as i64).rem_euclid(2);
                            match cx + cy {
                                0 => cloth_a,
                                1 => mix(cloth_a, cloth_b, 0.5),
                                _ => cloth_b,
                            }
                        } else {
                            cloth_a
                        };
                        let t = 1.0 + weave + 0.12 * mott;
                        [base[0] * t, base[1] * t, base[2] * t]
                    }
                    Surface::Laminate => {
                        let speck = lattice(x as i32, y as i32, seed) - 0.5;
                        let mott = fbm(tx * 0.01, ty * 0.01, 3, seed ^ 19) - 0.5;
                        let t = 1.0 + 0.05 * speck + 0.08 * mott;
                        [lam[0] * t, lam[1] * t, lam[2] * t]
                    }
                }
            };
            let d2 = ((xf - lx) / wf).powi(2) + ((yf - ly) / hf).powi(2);
            let g = 1.0 - lit + lit * 2.0 * (-d2 * 2.5).exp()
                - 0.12 * (((xf / wf) - 0.5).powi(2) + ((yf / hf) - 0.5).powi(2));
            for ch in c.iter_mut() {
                *ch = (*ch * g).clamp(0.0, 255.0);
            }
            cv.rgb[(y * w + x) as usize] = c;
        }
    }
    let table = Table { surface, horizon };
    clutter(&mut cv, &table, r);
    (cv, table)
}

fn clutter(cv: &mut Canvas, t: &Table, r: &mut ChaCha8Rng) {
    let (w, h) = (cv.w as f32, cv.h as f32);
    let y0 = t.horizon + 8.0;
    let flat = Shade {
        rim: 1.0,
        rim_dark: 0.05,
        grain: 0.0,
        grain_seed: 0,
        light: [0.0, -1.0],
    };
    let at = |r: &mut ChaCha8Rng| [r.random_range(0.0..w), r.random_range(y0..h)];
    // Stains and marks.
    for _ in 0..r.random_range(3..9) {
        let c = at(r);
        let k = depth_scale(c[1], t.horizon, h);
        let rad = r.random_range(3.0..14.0) * k;
        let e = Shape::Ellipse {
            c,
            r: [rad, rad * r.random_range(0.4..1.0)],
            angle: r.random_range(0.0..std::f32::consts::PI),
        };
        draw_shape_shadow(cv, &e, [0.0, 0.0], rad * 0.5, r.random_range(0.05..0.15));
    }
    // Scratches.
    for _ in 0..r.random_range(2..8) {
        let a = at(r);
        let len = r.random_range(10.0..40.0);
        let ang: f32 = r.random_range(0.0..std::f32::consts::TAU);
        let b = [a[0] + ang.cos() * len, a[1] + ang.sin() * len];
        let i = cv.rgb[(a[1].clamp(0.0, h - 1.0) as usize) * cv.w as usize
            + a[0].clamp(0.0, w - 1.0) as usize];
        let col = if r.random_bool(0.5) {
            [i[0] * 1.15, i[1] * 1.15, i[2] * 1.15]
        } else {
            [i[0] * 0.8, i[1] * 0.8, i[2] * 0.8]
        };
        draw_shape(
            cv,
            &Shape::Capsule {
                a,
                b,
                ra: 0.6,
                rb: 0.4,
            },
            col,
            &flat,
            None,
        );
    }
    // Papers with lines of "text", and sticky notes.
    for _ in 0..r.random_range(0..3) {
        let c = at(r);
        let k = depth_scale(c[1], t.horizon, h);
        let (pw, ph) = (
            r.random_range(60.0..110.0) * k,
            r.random_range(70.0..120.0) * k * 0.7,
        );
        let ang: f32 = r.random_range(-0.6..0.6);
        let (s, co) = ang.sin_cos();
        let corner = |u: f32, v: f32| [c[0] + co * u - s * v, c[1] + s * u + co * v];
        let pts = vec![
            corner(-pw / 2.0, -ph / 2.0),
            corner(pw / 2.0, -ph / 2.0),
            corner(pw / 2.0, ph / 2.0),
            corner(-pw / 2.0, ph / 2.0),
        ];
        let paper = Shape::Poly { pts, round: 0.5 };
        draw_shape_shadow(cv, &paper, [1.5, 2.0], 2.0, 0.18);
        let tint = r.random_range(0.0..1.0f32);
        let col = mix([238.0, 238.0, 232.0], [236.0, 226.0, 190.0], tint);
        draw_shape(
            cv,
            &paper,
            col,
            &Shade {
                rim: 2.0,
                rim_dark: 0.05,
                ..flat
            },
            None,
        );
        let lines = (ph / (7.0 * k)) as i32;
        for li in 1..lines.max(1) {
            let v = -ph / 2.0 + li as f32 * 7.0 * k;
            let u1 = pw / 2.0 - 6.0 * k - r.random_range(0.0..pw * 0.4);
            let a = corner(-pw / 2.0 + 6.0 * k, v);
            let b = corner(u1, v);
            draw_shape(
                cv,
                &Shape::Capsule {
                    a,
                    b,
                    ra: 0.7 * k,
                    rb: 0.7 * k,
                },
                [90.0, 90.0, 100.0],
                &flat,
                None,
            );
        }
    }
    for _ in 0..r.random_range(0..3) {
        let c = at(r);
        let k = depth_scale(c[1], t.horizon, h);
        let sz = r.random_range(22.0..34.0) * k;
        let ang: f32 = r.random_range(-0.4..0.4);
        let (s, co) = ang.sin_cos();
        let corner = |u: f32, v: f32| [c[0] + co * u - s * v, c[1] + s * u + co * v];
        let pts = vec![
            corner(-sz, -sz * 0.7),
            corner(sz, -sz * 0.7),
            corner(sz, sz * 0.7),
            corner(-sz, sz * 0.7),
        ];
        let col = [
            [250.0, 230.0, 90.0],
            [250.0, 150.0, 180.0],
            [140.0, 220.0, 240.0],
            [170.0, 230.0, 120.0],
        ][r.random_range(0..4)];
        let note = Shape::Poly { pts, round: 0.5 };
        draw_shape_shadow(cv, &note, [1.0, 1.5], 1.5, 0.15);
        draw_shape(
            cv,
            &note,
            col,
            &Shade {
                rim: 2.0,
                rim_dark: 0.06,
                ..flat
            },
            None,
        );
    }
    // Cables: smooth random curves entering from an edge.
    for _ in 0..r.random_range(0..3) {
        let mut p = [
            if r.random_bool(0.5) { -10.0 } else { w + 10.0 },
            r.random_range(y0 + 20.0..h),
        ];
        let mut ang: f32 = if p[0] < 0.0 {
            r.random_range(-0.5..0.5)
        } else {
            std::f32::consts::PI + r.random_range(-0.5..0.5)
        };
        let col = [
            [30.0, 30.0, 32.0],
            [220.0, 220.0, 215.0],
            [40.0, 40.0, 120.0],
        ][r.random_range(0..3)];
        let rad = r.random_range(2.0..3.5) * depth_scale(p[1], t.horizon, h);
        let shade = Shade {
            rim: rad,
            rim_dark: 0.5,
            grain: 0.0,
            grain_seed: 0,
            light: [-0.5, -0.85],
        };
        for _ in 0..r.random_range(12..30) {
            ang += r.random_range(-0.35..0.35);
            let q = [p[0] + ang.cos() * 14.0, p[1] + ang.sin() * 14.0];
            let seg = Shape::Capsule {
                a: p,
                b: q,
                ra: rad,
                rb: rad,
            };
            draw_shape_shadow(cv, &seg, [1.5, 2.5], 2.5, 0.2);
            draw_shape(cv, &seg, col, &shade, None);
            p = q;
            if p[1] < y0 || p[1] > h + 20.0 {
                break;
            }
        }
    }
}
