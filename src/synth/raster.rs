//! Compositing: a float RGB canvas with an id buffer, premultiplied sprites placed by a similarity
//! transform, signed-distance shapes for the hand, and soft shadows.
//!
//! Every opaque write also writes the id buffer (a pixel belongs to whatever covers ≥ 50 % of it),
//! which is where the ground-truth masks come from, so masks and pixels cannot disagree.

/// Id of pixels that show the table (or anything not tracked).
pub const ID_NONE: u8 = 0;

/// A frame being composed: linear-ish float RGB in 0..255 plus one id per pixel.
#[derive(Clone)]
pub struct Canvas {
    pub w: u32,
    pub h: u32,
    pub rgb: Vec<[f32; 3]>,
    pub ids: Vec<u8>,
}

impl Canvas {
    pub fn new(w: u32, h: u32, fill: [f32; 3]) -> Self {
        let n = w as usize * h as usize;
        Self {
            w,
            h,
            rgb: vec![fill; n],
            ids: vec![ID_NONE; n],
        }
    }

    /// Copy the `w × h` window of `src` whose top-left is at `(x0, y0)` into `self`.
    pub fn copy_window(&mut self, src: &Canvas, x0: i32, y0: i32) {
        let x0 = x0.clamp(0, src.w.saturating_sub(self.w) as i32) as usize;
        let y0 = y0.clamp(0, src.h.saturating_sub(self.h) as i32) as usize;
        let (w, sw) = (self.w as usize, src.w as usize);
        for y in 0..self.h as usize {
            let s = (y0 + y) * sw + x0;
            self.rgb[y * w..(y + 1) * w].copy_from_slice(&src.rgb[s..s + w]);
            self.ids[y * w..(y + 1) * w].copy_from_slice(&src.ids[s..s + w]);
        }
    }

    #[inline]
    fn blend(&mut self, i: usize, c: [f32; 3], a: f32) {
        let p = &mut self.rgb[i];
        p[0] = c[0] * a + p[0] * (1.0 - a);
        p[1] = c[1] * a + p[1] * (1.0 - a);
        p[2] = c[2] * a + p[2] * (1.0 - a);
    }

    /// Clipped integer pixel range covering the float box.
    fn pixel_range(
        &self,
        x0: f32,
        y0: f32,
        x1: f32,
        y1: f32,
    ) -> Option<(usize, usize, usize, usize)> {
        if !(x0.is_finite() && y0.is_finite() && x1.is_finite() && y1.is_finite()) {
            return None;
        }
        let xa = x0.floor().max(0.0) as i64;
        let ya = y0.floor().max(0.0) as i64;
        let xb = (x1.ceil() as i64).min(self.w as i64);
        let yb = (y1.ceil() as i64).min(self.h as i64);
        (xa < xb && ya < yb).then_some((xa as usize, ya as usize, xb as usize, yb as usize))
    }
}

/// Which 8×8 texel tiles of a sprite have any non-zero alpha, so that the (mostly transparent)
/// corners of a placed sprite's bounding box cost one lookup per pixel instead of a bilinear
/// sample. Tile `T` covers texels `8T − 1 ..= 8T + 7`: every texel a bilinear sample with
/// integer part `ix` reads (`ix`, `ix + 1`) lies in tile `(ix + 1) / 8`, so a sample in an
/// empty tile is exactly zero and skipping it changes no pixel.
#[derive(Clone)]
struct Occupancy {
    tw: usize,
    th: usize,
    any: Vec<bool>,
}

impl Occupancy {
    const SHIFT: u32 = 3;

    fn new(w: u32, h: u32, alpha: impl Fn(usize) -> u8) -> Self {
        let (w, h) = (w as usize, h as usize);
        let (tw, th) = ((w >> Self::SHIFT) + 1, (h >> Self::SHIFT) + 1);
        let mut any = vec![false; tw * th];
        for y in 0..h {
            for x in 0..w {
                if alpha(y * w + x) == 0 {
                    continue;
                }
                // Texel x lies in tiles x / 8 and (x + 1) / 8 (two of them when x ≡ 7 mod 8).
                for ty in [y >> Self::SHIFT, (y + 1) >> Self::SHIFT] {
                    for tx in [x >> Self::SHIFT, (x + 1) >> Self::SHIFT] {
                        any[ty * tw + tx] = true;
                    }
                }
            }
        }
        Self { tw, th, any }
    }

    /// Whether the bilinear sample whose top-left texel is `(ix, iy)` can be non-zero.
    #[inline]
    fn may_cover(&self, ix: i32, iy: i32) -> bool {
        if ix < -1 || iy < -1 {
            return false;
        }
        let (tx, ty) = (
            ((ix + 1) as usize) >> Self::SHIFT,
            ((iy + 1) as usize) >> Self::SHIFT,
        );
        tx < self.tw && ty < self.th && self.any[ty * self.tw + tx]
    }
}

/// A pre-rendered view: premultiplied RGBA, pivot at `anchor` (sprite pixels).
#[derive(Clone)]
pub struct Sprite {
    pub w: u32,
    pub h: u32,
    pub rgba: Vec<[u8; 4]>,
    pub anchor: [f32; 2],
    occ: Occupancy,
}

/// Where a sprite goes: its anchor lands on `(cx, cy)`, scaled and rotated (radians, clockwise on
/// screen since y points down).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Placement {
    pub cx: f32,
    pub cy: f32,
    pub scale: f32,
    pub angle: f32,
}

impl Sprite {
    pub fn new(w: u32, h: u32, rgba: Vec<[u8; 4]>, anchor: [f32; 2]) -> Self {
        assert_eq!(rgba.len(), w as usize * h as usize, "sprite size");
        let occ = Occupancy::new(w, h, |i| rgba[i][3]);
        Self {
            w,
            h,
            rgba,
            anchor,
            occ,
        }
    }

    #[inline]
    fn texel(&self, x: i32, y: i32) -> [f32; 4] {
        if x < 0 || y < 0 || x >= self.w as i32 || y >= self.h as i32 {
            return [0.0; 4];
        }
        let p = self.rgba[y as usize * self.w as usize + x as usize];
        [p[0] as f32, p[1] as f32, p[2] as f32, p[3] as f32]
    }

    /// Bilinear sample at continuous sprite coordinates (pixel centres at +0.5).
    #[inline]
    fn sample(&self, sx: f32, sy: f32) -> [f32; 4] {
        let (ix, iy, tx, ty) = split(sx - 0.5, sy - 0.5);
        if !self.occ.may_cover(ix, iy) {
            return [0.0; 4];
        }
        let a = self.texel(ix, iy);
        let b = self.texel(ix + 1, iy);
        let c = self.texel(ix, iy + 1);
        let d = self.texel(ix + 1, iy + 1);
        let mut o = [0.0; 4];
        for k in 0..4 {
            let top = a[k] + (b[k] - a[k]) * tx;
            let bot = c[k] + (d[k] - c[k]) * tx;
            o[k] = top + (bot - top) * ty;
        }
        o
    }

    /// Screen-space bounds of the placed sprite.
    pub fn bounds(&self, p: &Placement) -> [f32; 4] {
        placed_bounds(self.w, self.h, self.anchor, p)
    }
}

/// Screen-space bounds of a `w × h` image pivoting at `anchor`, placed by `p`.
fn placed_bounds(w: u32, h: u32, anchor: [f32; 2], p: &Placement) -> [f32; 4] {
    let (s, c) = p.angle.sin_cos();
    let mut b = [f32::MAX, f32::MAX, f32::MIN, f32::MIN];
    for (x, y) in [
        (0.0, 0.0),
        (w as f32, 0.0),
        (0.0, h as f32),
        (w as f32, h as f32),
    ] {
        let (dx, dy) = ((x - anchor[0]) * p.scale, (y - anchor[1]) * p.scale);
        let (gx, gy) = (p.cx + c * dx - s * dy, p.cy + s * dx + c * dy);
        b = [b[0].min(gx), b[1].min(gy), b[2].max(gx), b[3].max(gy)];
    }
    b
}

/// Integer and fractional parts for bilinear sampling. Truncation after an offset replaces
/// `floor`, which is a libm call here; sprite coordinates are always > −4096.
#[inline]
fn split(x: f32, y: f32) -> (i32, i32, f32, f32) {
    let ix = (x + 4096.0) as i32 - 4096;
    let iy = (y + 4096.0) as i32 - 4096;
    (ix, iy, x - ix as f32, y - iy as f32)
}

/// Visit every canvas pixel under a placed sprite with the sprite coordinates of its centre.
fn for_each_covered(
    canvas_w: u32,
    range: Option<(usize, usize, usize, usize)>,
    anchor: [f32; 2],
    p: &Placement,
    mut f: impl FnMut(usize, f32, f32),
) {
    let Some((x0, y0, x1, y1)) = range else {
        return;
    };
    let (s, c) = p.angle.sin_cos();
    let inv = 1.0 / p.scale.max(1e-6);
    for y in y0..y1 {
        let dy = y as f32 + 0.5 - p.cy;
        for x in x0..x1 {
            let dx = x as f32 + 0.5 - p.cx;
            // Inverse rotation, then inverse scale.
            let sx = (c * dx + s * dy) * inv + anchor[0];
            let sy = (-s * dx + c * dy) * inv + anchor[1];
            f(y * canvas_w as usize + x, sx, sy);
        }
    }
}

/// Composite `sprite` with colour multiplier `tint`; pixels ≥ 50 % covered get `id` (when given).
/// Returns the number of pixels that are ≥ 50 % covered inside the canvas (the unoccluded area).
pub fn draw_sprite(
    cv: &mut Canvas,
    sprite: &Sprite,
    p: &Placement,
    tint: [f32; 3],
    id: Option<u8>,
) -> u64 {
    let b = sprite.bounds(p);
    let range = cv.pixel_range(b[0], b[1], b[2], b[3]);
    let mut area = 0u64;
    let w = cv.w;
    let (rgb, ids) = (&mut cv.rgb, &mut cv.ids);
    for_each_covered(w, range, sprite.anchor, p, |i, sx, sy| {
        let t = sprite.sample(sx, sy);
        let a = t[3] * (1.0 / 255.0);
        if a <= 1.0 / 512.0 {
            return;
        }
        let px = &mut rgb[i];
        for k in 0..3 {
            px[k] = t[k] * tint[k] + px[k] * (1.0 - a);
        }
        if a >= 0.5 {
            area += 1;
            if let Some(id) = id {
                ids[i] = id;
            }
        }
    });
    area
}

/// A single-channel soft shadow (0..255 opacity), placed like a sprite.
#[derive(Clone)]
pub struct ShadowSprite {
    pub w: u32,
    pub h: u32,
    pub alpha: Vec<u8>,
    pub anchor: [f32; 2],
    occ: Occupancy,
}

impl ShadowSprite {
    pub fn new(w: u32, h: u32, alpha: Vec<u8>, anchor: [f32; 2]) -> Self {
        assert_eq!(alpha.len(), w as usize * h as usize, "shadow size");
        let occ = Occupancy::new(w, h, |i| alpha[i]);
        Self {
            w,
            h,
            alpha,
            anchor,
            occ,
        }
    }

    #[inline]
    fn sample(&self, sx: f32, sy: f32) -> f32 {
        let (ix, iy, tx, ty) = split(sx - 0.5, sy - 0.5);
        if !self.occ.may_cover(ix, iy) {
            return 0.0;
        }
        let g = |x: i32, y: i32| -> f32 {
            if x < 0 || y < 0 || x >= self.w as i32 || y >= self.h as i32 {
                0.0
            } else {
                self.alpha[y as usize * self.w as usize + x as usize] as f32
            }
        };
        let top = g(ix, iy) + (g(ix + 1, iy) - g(ix, iy)) * tx;
        let bot = g(ix, iy + 1) + (g(ix + 1, iy + 1) - g(ix, iy + 1)) * tx;
        (top + (bot - top) * ty) * (1.0 / 255.0)
    }
}

/// Darken the canvas under the shadow by up to `strength` (0..1). Ids are untouched: a shadow is
/// not an object.
pub fn draw_shadow(cv: &mut Canvas, sh: &ShadowSprite, p: &Placement, strength: f32) {
    let b = placed_bounds(sh.w, sh.h, sh.anchor, p);
    let range = cv.pixel_range(b[0], b[1], b[2], b[3]);
    let w = cv.w;
    let rgb = &mut cv.rgb;
    for_each_covered(w, range, sh.anchor, p, |i, sx, sy| {
        let a = sh.sample(sx, sy) * strength;
        if a > 0.002 {
            let k = 1.0 - a;
            let px = &mut rgb[i];
            px[0] *= k;
            px[1] *= k;
            px[2] *= k;
        }
    });
}

/// A 2-D shape given by a signed distance (negative inside), in canvas pixels.
#[derive(Clone, Debug)]
pub enum Shape {
    /// Segment `a`–`b` with radius going linearly from `ra` to `rb` (a finger bone, an arm).
    Capsule {
        a: [f32; 2],
        b: [f32; 2],
        ra: f32,
        rb: f32,
    },
    /// Convex or concave polygon, rounded by `round` pixels.
    Poly { pts: Vec<[f32; 2]>, round: f32 },
    /// Ellipse centred at `c` with semi-axes `r` rotated by `angle`.
    Ellipse {
        c: [f32; 2],
        r: [f32; 2],
        angle: f32,
    },
}

impl Shape {
    pub fn sdf(&self, p: [f32; 2]) -> f32 {
        match self {
            Shape::Capsule { a, b, ra, rb } => {
                let (bax, bay) = (b[0] - a[0], b[1] - a[1]);
                let (pax, pay) = (p[0] - a[0], p[1] - a[1]);
                let l2 = (bax * bax + bay * bay).max(1e-9);
                let t = ((pax * bax + pay * bay) / l2).clamp(0.0, 1.0);
                let (dx, dy) = (pax - bax * t, pay - bay * t);
                (dx * dx + dy * dy).sqrt() - (ra + (rb - ra) * t)
            }
            Shape::Poly { pts, round } => poly_sdf(pts, p) - round,
            Shape::Ellipse { c, r, angle } => {
                let (s, co) = angle.sin_cos();
                let (dx, dy) = (p[0] - c[0], p[1] - c[1]);
                let (u, v) = (
                    (co * dx + s * dy) / r[0].max(1e-3),
                    (-s * dx + co * dy) / r[1].max(1e-3),
                );
                // First-order distance: exact on the axes, good enough for soft edges.
                let k = (u * u + v * v).sqrt();
                (k - 1.0) * r[0].min(r[1])
            }
        }
    }

    /// Bounding box `[x0, y0, x1, y1]` grown by `pad`.
    pub fn bounds(&self, pad: f32) -> [f32; 4] {
        match self {
            Shape::Capsule { a, b, ra, rb } => {
                let r = ra.max(*rb) + pad;
                [
                    a[0].min(b[0]) - r,
                    a[1].min(b[1]) - r,
                    a[0].max(b[0]) + r,
                    a[1].max(b[1]) + r,
                ]
            }
            Shape::Poly { pts, round } => {
                let mut bb = [f32::MAX, f32::MAX, f32::MIN, f32::MIN];
                for q in pts {
                    bb = [
                        bb[0].min(q[0]),
                        bb[1].min(q[1]),
                        bb[2].max(q[0]),
                        bb[3].max(q[1]),
                    ];
                }
                let r = round + pad;
                [bb[0] - r, bb[1] - r, bb[2] + r, bb[3] + r]
            }
            Shape::Ellipse { c, r, .. } => {
                let m = r[0].max(r[1]) + pad;
                [c[0] - m, c[1] - m, c[0] + m, c[1] + m]
            }
        }
    }
}

/// Exact signed distance to a simple polygon (Inigo Quilez's formulation).
fn poly_sdf(v: &[[f32; 2]], p: [f32; 2]) -> f32 {
    let n = v.len();
    if n == 0 {
        return f32::MAX;
    }
    let d0 = [p[0] - v[0][0], p[1] - v[0][1]];
    let mut d = d0[0] * d0[0] + d0[1] * d0[1];
    let mut s = 1.0f32;
    let mut j = n - 1;
    for i in 0..n {
        let e = [v[j][0] - v[i][0], v[j][1] - v[i][1]];
        let w = [p[0] - v[i][0], p[1] - v[i][1]];
        let t =
            ((w[0] * e[0] + w[1] * e[1]) / (e[0] * e[0] + e[1] * e[1]).max(1e-12)).clamp(0.0, 1.0);
        let b = [w[0] - e[0] * t, w[1] - e[1] * t];
        d = d.min(b[0] * b[0] + b[1] * b[1]);
        let c1 = p[1] >= v[i][1];
        let c2 = p[1] < v[j][1];
        let c3 = e[0] * w[1] > e[1] * w[0];
        if (c1 && c2 && c3) || (!c1 && !c2 && !c3) {
            s = -s;
        }
        j = i;
    }
    s * d.sqrt()
}

/// How a shape is shaded: darker towards its rim over `rim` pixels, a grain texture of
/// amplitude `grain`, and an optional lighter side (`light` = direction of the light in screen
/// space, used for capsules).
#[derive(Clone, Copy, Debug)]
pub struct Shade {
    pub rim: f32,
    pub rim_dark: f32,
    pub grain: f32,
    pub grain_seed: u32,
    pub light: [f32; 2],
}

/// Visit the pixels of `[x0, x1) × [y0, y1)` whose distance (from `sdf`, 1-Lipschitz up to the
/// taper of a capsule) can be below `cutoff`, in 8×8 tiles: tiles whose centre is far enough
/// outside are skipped, so cost follows the shape's area rather than its bounding box.
///
/// `solid = Some((below, d))`: where every pixel of a tile is certainly deeper than `below`, `f`
/// gets the distance `d` instead of each pixel's own — for callers whose output no longer depends
/// on the distance that deep inside, so the result is the same without evaluating it.
fn for_near_pixels(
    range: (usize, usize, usize, usize),
    cutoff: f32,
    solid: Option<(f32, f32)>,
    sdf: impl Fn([f32; 2]) -> f32,
    mut f: impl FnMut(usize, usize, f32),
) {
    const T: usize = 8;
    // Half the tile diagonal, with slack for the tapered capsule's distance approximation.
    let reach = (T as f32) * std::f32::consts::FRAC_1_SQRT_2 * 1.25;
    let (x0, y0, x1, y1) = range;
    for ty in (y0..y1).step_by(T) {
        for tx in (x0..x1).step_by(T) {
            let c = [tx as f32 + T as f32 * 0.5, ty as f32 + T as f32 * 0.5];
            let dc = sdf(c);
            if dc > cutoff + reach {
                continue;
            }
            if let Some((below, d)) = solid
                && dc + reach < below
            {
                for y in ty..(ty + T).min(y1) {
                    for x in tx..(tx + T).min(x1) {
                        f(x, y, d);
                    }
                }
                continue;
            }
            for y in ty..(ty + T).min(y1) {
                for x in tx..(tx + T).min(x1) {
                    let d = sdf([x as f32 + 0.5, y as f32 + 0.5]);
                    if d < cutoff {
                        f(x, y, d);
                    }
                }
            }
        }
    }
}

/// A 64×64 tile of smooth noise in [-0.5, 0.5) for skin and material grain: one lookup per pixel
/// instead of evaluating lattice noise.
fn grain_tile() -> &'static [f32] {
    static TILE: std::sync::OnceLock<Vec<f32>> = std::sync::OnceLock::new();
    TILE.get_or_init(|| {
        (0..64 * 64)
            .map(|i| {
                crate::synth::noise::value((i % 64) as f32 * 0.7, (i / 64) as f32 * 0.7, 0x5eed)
                    - 0.5
            })
            .collect()
    })
}

/// Fill `shape` with `color`, soft edges of one pixel; pixels ≥ 50 % covered get `id`.
pub fn draw_shape(cv: &mut Canvas, shape: &Shape, color: [f32; 3], shade: &Shade, id: Option<u8>) {
    let b = shape.bounds(1.0);
    let Some(range) = cv.pixel_range(b[0], b[1], b[2], b[3]) else {
        return;
    };
    let axis = match shape {
        Shape::Capsule { a, b, .. } => {
            let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
            let l = (dx * dx + dy * dy).sqrt().max(1e-6);
            Some((*a, [-dy / l, dx / l]))
        }
        _ => None,
    };
    let w = cv.w as usize;
    let grain = grain_tile();
    let (gx, gy) = (
        (shade.grain_seed & 63) as usize,
        ((shade.grain_seed >> 6) & 63) as usize,
    );
    let rim_inv = 1.0 / shade.rim.max(0.5);
    // Deeper than the rim (and than the half-pixel edge), coverage and rim shading are constant.
    let solid = (-shade.rim.max(0.5) * 1.001 - 1e-3, -1e30);
    for_near_pixels(
        range,
        0.5,
        Some(solid),
        |p| shape.sdf(p),
        |x, y, d| {
            let cov = (0.5 - d).min(1.0);
            let depth = (-d * rim_inv).clamp(0.0, 1.0);
            let mut k = 1.0 - shade.rim_dark * (1.0 - depth * (2.0 - depth));
            if let Some((a, n)) = axis {
                // Signed lateral offset across the capsule: light on one side, dark on the other.
                let lat = (x as f32 + 0.5 - a[0]) * n[0] + (y as f32 + 0.5 - a[1]) * n[1];
                let side = n[0] * shade.light[0] + n[1] * shade.light[1];
                k *= 1.0 + 0.10 * side * (lat / (shade.rim.max(1.0) * 2.0)).clamp(-1.0, 1.0);
            }
            if shade.grain > 0.0 {
                k *= 1.0 + shade.grain * grain[((y + gy) & 63) * 64 + ((x + gx) & 63)];
            }
            let i = y * w + x;
            cv.blend(i, [color[0] * k, color[1] * k, color[2] * k], cov);
            if cov >= 0.5
                && let Some(id) = id
            {
                cv.ids[i] = id;
            }
        },
    );
}

/// Soft shadow of `shape` displaced by `offset`, fading over `soft` pixels, at most `strength`.
pub fn draw_shape_shadow(
    cv: &mut Canvas,
    shape: &Shape,
    offset: [f32; 2],
    soft: f32,
    strength: f32,
) {
    let b = shape.bounds(soft);
    let Some(range) = cv.pixel_range(
        b[0] + offset[0],
        b[1] + offset[1],
        b[2] + offset[0],
        b[3] + offset[1],
    ) else {
        return;
    };
    let w = cv.w as usize;
    let soft = soft.max(0.5);
    let rgb = &mut cv.rgb;
    // At depth `soft` the smoothstep saturates: every deeper pixel gets the full `strength`.
    for_near_pixels(
        range,
        soft,
        Some((-soft, -soft)),
        |p| shape.sdf([p[0] - offset[0], p[1] - offset[1]]),
        |x, y, d| {
            let t = ((soft - d) / (2.0 * soft)).clamp(0.0, 1.0);
            let a = strength * t * t * (3.0 - 2.0 * t);
            let px = &mut rgb[y * w + x];
            let k = 1.0 - a;
            px[0] *= k;
            px[1] *= k;
            px[2] *= k;
        },
    );
}

/// Separable box blur of a single-channel image, `passes` times (≈ Gaussian for 3 passes).
pub fn box_blur(data: &mut [f32], w: usize, h: usize, radius: usize, passes: usize) {
    if radius == 0 || w == 0 || h == 0 {
        return;
    }
    let mut tmp = vec![0.0f32; data.len()];
    let norm = 1.0 / (2 * radius + 1) as f32;
    for _ in 0..passes {
        for y in 0..h {
            let row = &data[y * w..(y + 1) * w];
            let mut acc: f32 =
                (0..=radius).map(|k| row[k.min(w - 1)]).sum::<f32>() + row[0] * radius as f32;
            for x in 0..w {
                tmp[y * w + x] = acc * norm;
                let add = row[(x + radius + 1).min(w - 1)];
                let sub = row[x.saturating_sub(radius)];
                acc += add - sub;
            }
        }
        for x in 0..w {
            let col = |y: usize| tmp[y * w + x];
            let mut acc: f32 =
                (0..=radius).map(|k| col(k.min(h - 1))).sum::<f32>() + col(0) * radius as f32;
            for y in 0..h {
                data[y * w + x] = acc * norm;
                acc += col((y + radius + 1).min(h - 1)) - col(y.saturating_sub(radius));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square_sprite(n: u32) -> Sprite {
        Sprite::new(
            n,
            n,
            vec![[200, 100, 50, 255]; (n * n) as usize],
            [n as f32 / 2.0, n as f32 / 2.0],
        )
    }

    #[test]
    fn sprite_area_scales_and_sets_ids() {
        let mut cv = Canvas::new(100, 100, [10.0; 3]);
        let s = square_sprite(20);
        let p = Placement {
            cx: 50.0,
            cy: 50.0,
            scale: 1.5,
            angle: 0.0,
        };
        let area = draw_sprite(&mut cv, &s, &p, [1.0; 3], Some(7));
        // 30 x 30 square: the bilinear edge rows are half covered.
        assert!((area as i64 - 900).abs() <= 62, "area {area}");
        let ids = cv.ids.iter().filter(|i| **i == 7).count() as u64;
        assert_eq!(ids, area);
        assert_eq!(cv.rgb[50 * 100 + 50], [200.0, 100.0, 50.0]);
        assert_eq!(cv.ids[0], ID_NONE);
    }

    /// The occupancy skip must never drop a non-zero bilinear sample: compare against the
    /// plain four-texel interpolation at random positions around sparse sprites.
    #[test]
    fn occupancy_skips_only_zero_samples() {
        use rand::{Rng, SeedableRng};
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for (w, h) in [(1, 1), (7, 9), (8, 8), (17, 23), (40, 33)] {
            let n = (w * h) as usize;
            // Isolated texels, so most tiles are empty and edges of tiles are exercised.
            let alpha: Vec<u8> = (0..n)
                .map(|_| {
                    if r.random_range(0..25) == 0 {
                        r.random_range(1..=255)
                    } else {
                        0
                    }
                })
                .collect();
            let sh = ShadowSprite::new(w, h, alpha.clone(), [0.0; 2]);
            let sp = Sprite::new(
                w,
                h,
                alpha.iter().map(|&a| [a, a, a, a]).collect(),
                [0.0; 2],
            );
            let g = |x: i32, y: i32| -> f32 {
                if x < 0 || y < 0 || x >= w as i32 || y >= h as i32 {
                    0.0
                } else {
                    alpha[y as usize * w as usize + x as usize] as f32
                }
            };
            for _ in 0..20_000 {
                let sx = r.random_range(-3.0..w as f32 + 3.0);
                let sy = r.random_range(-3.0..h as f32 + 3.0);
                let (ix, iy, tx, ty) = split(sx - 0.5, sy - 0.5);
                let top = g(ix, iy) + (g(ix + 1, iy) - g(ix, iy)) * tx;
                let bot = g(ix, iy + 1) + (g(ix + 1, iy + 1) - g(ix, iy + 1)) * tx;
                let want = top + (bot - top) * ty;
                assert_eq!(
                    sh.sample(sx, sy),
                    want * (1.0 / 255.0),
                    "{w}x{h} at {sx},{sy}"
                );
                assert_eq!(sp.sample(sx, sy)[3], want, "{w}x{h} at {sx},{sy}");
            }
        }
    }

    #[test]
    fn rotated_sprite_keeps_area_and_clips() {
        let mut cv = Canvas::new(64, 64, [0.0; 3]);
        let s = square_sprite(20);
        let p = Placement {
            cx: 32.0,
            cy: 32.0,
            scale: 1.0,
            angle: 0.7,
        };
        let a = draw_sprite(&mut cv, &s, &p, [1.0; 3], Some(1));
        assert!((a as i64 - 400).abs() < 30, "area {a}");
        let mut cv = Canvas::new(64, 64, [0.0; 3]);
        let p = Placement {
            cx: 0.0,
            cy: 0.0,
            scale: 1.0,
            angle: 0.0,
        };
        let a = draw_sprite(&mut cv, &s, &p, [1.0; 3], Some(1));
        assert!((a as i64 - 100).abs() < 12, "clipped area {a}");
    }

    #[test]
    fn polygon_sdf_signs() {
        let sq = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]];
        assert!((poly_sdf(&sq, [5.0, 5.0]) + 5.0).abs() < 1e-5);
        assert!((poly_sdf(&sq, [15.0, 5.0]) - 5.0).abs() < 1e-5);
        let cap = Shape::Capsule {
            a: [0.0, 0.0],
            b: [10.0, 0.0],
            ra: 2.0,
            rb: 2.0,
        };
        assert!((cap.sdf([5.0, 3.0]) - 1.0).abs() < 1e-5);
    }

    #[test]
    fn shapes_fill_their_inside() {
        let mut cv = Canvas::new(40, 40, [0.0; 3]);
        let sh = Shade {
            rim: 3.0,
            rim_dark: 0.3,
            grain: 0.0,
            grain_seed: 0,
            light: [0.0, -1.0],
        };
        draw_shape(
            &mut cv,
            &Shape::Capsule {
                a: [10.0, 20.0],
                b: [30.0, 20.0],
                ra: 4.0,
                rb: 4.0,
            },
            [100.0; 3],
            &sh,
            Some(3),
        );
        let n = cv.ids.iter().filter(|i| **i == 3).count();
        // 20 x 8 rectangle + two half discs of radius 4.
        let expect = 20.0 * 8.0 + std::f32::consts::PI * 16.0;
        assert!((n as f32 - expect).abs() < 12.0, "{n} vs {expect}");
        assert_eq!(cv.ids[20 * 40 + 20], 3);
        assert_eq!(cv.ids[5 * 40 + 5], ID_NONE);
    }

    #[test]
    fn blur_preserves_mass() {
        let (w, h) = (30, 20);
        let mut d = vec![0.0f32; w * h];
        d[10 * w + 15] = 100.0;
        box_blur(&mut d, w, h, 2, 3);
        let s: f32 = d.iter().sum();
        assert!((s - 100.0).abs() < 1e-2, "{s}");
        assert!(d[10 * w + 15] < 100.0 && d[10 * w + 16] > 0.0);
    }
}
