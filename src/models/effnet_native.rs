//! EfficientNet-Lite0 up to c3/c4, run natively in channels-last layout.
//!
//! tract runs the same graph correctly, but at 640×480 on 2 cores it spends most of its time
//! on depthwise convolutions (about 8 GMAC/s), separate ReLU6 passes, and moving the large
//! expanded activations of the first blocks through memory. Here each inverted-residual block
//! (1×1 expand, depthwise, 1×1 project, residual add) is one [`Op::Block`] run row by row, so
//! its expanded activation stays in cache; the 1×1 convolutions use prepacked weights and an
//! AVX2 kernel with bias, ReLU6 and residual in the store, and the depthwise ones an AVX2
//! kernel over 4 pixels × 16 channels. The graph is read from the ONNX file itself (the one
//! `effnet_export` writes), so the two paths cannot drift apart; tract stays the reference (see
//! the tests) and runs everything else (c5, logits). Other targets run the same plan on
//! portable loops and `gemm`.

use std::collections::{HashMap, HashSet};
use std::path::Path;
use std::sync::Mutex;

use anyhow::{Context, Result, bail, ensure};
use image::RgbImage;
use prost::Message;
use rayon::prelude::*;
use tract_onnx::pb;

/// A channels-last activation: `data[(y * w + x) * c + ch]`.
#[derive(Debug, Clone)]
pub struct Hwc {
    pub h: usize,
    pub w: usize,
    pub c: usize,
    pub data: Vec<f32>,
}

impl Hwc {
    /// The same values channel-major (`[c][y][x]`), the layout the heads read.
    pub fn to_chw(&self) -> Vec<f32> {
        let plane = self.h * self.w;
        let mut out = vec![0f32; self.c * plane];
        for (p, px) in self.data.chunks_exact(self.c).enumerate() {
            for (ch, &v) in px.iter().enumerate() {
                out[ch * plane + p] = v;
            }
        }
        out
    }
}

/// Output activation fused into a layer.
#[derive(Debug, Clone, Copy)]
struct Clamp {
    lo: f32,
    hi: f32,
}

impl Clamp {
    /// The bounds the kernels apply: none is (−∞, ∞).
    fn bounds(c: Option<Clamp>) -> (f32, f32) {
        c.map_or((f32::NEG_INFINITY, f32::INFINITY), |c| (c.lo, c.hi))
    }
}

#[derive(Debug)]
enum Op {
    Conv(Conv),
    /// Expand → depthwise → project (→ residual add), run row by row (see [`Block`]).
    Block(Box<Block>),
    Add,
    Clip(Clamp),
}

impl Op {
    /// The layer's role in an inverted-residual network, for the benchmark's split.
    fn kind(&self) -> &'static str {
        match self {
            Op::Conv(c) => match c.kind {
                ConvKind::Depthwise => "depthwise",
                ConvKind::Dense if c.k > 1 => "stem",
                ConvKind::Dense if c.cout > c.cin => "expand 1x1",
                ConvKind::Dense => "project 1x1",
            },
            Op::Block(_) => "block",
            Op::Add => "residual add",
            Op::Clip(_) => "clip",
        }
    }
}

/// Wall time of one layer of [`NativeC4::run_profiled`].
#[derive(Debug, Clone)]
pub struct LayerTime {
    pub name: String,
    pub kind: &'static str,
    pub ms: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ConvKind {
    /// Group 1, as (im2col when k > 1 or stride > 1) × weights. `w` is `[k·k·cin][cout]` in
    /// im2col order `(ky, kx, ci)`.
    Dense,
    /// One filter per channel (`cin == cout`); `w` is `[ky][kx][c]`.
    Depthwise,
}

#[derive(Debug)]
struct Conv {
    kind: ConvKind,
    k: usize,
    stride: usize,
    cin: usize,
    cout: usize,
    w: Vec<f32>,
    b: Vec<f32>,
    pads: Pads,
    /// Dense only: `w` as [`pack16`] lays it out, and `b` zero-padded to whole panels.
    packed: Vec<f32>,
    bias16: Vec<f32>,
}

impl Conv {
    /// Output height, width and the padding before the first row and column, for an input of
    /// `h`×`w`.
    fn geometry(&self, h: usize, w: usize) -> Result<(usize, usize, (usize, usize))> {
        let (ho, top) = self.pads.resolve(0, h, self.k, self.stride)?;
        let (wo, left) = self.pads.resolve(1, w, self.k, self.stride)?;
        Ok((ho, wo, (top, left)))
    }

    /// `out` (already sized by [`Self::geometry`]) from `x`, with the fused clamp.
    fn apply(&self, x: &Hwc, out: &mut Hwc, origin: (usize, usize), clamp: Option<Clamp>) {
        match self.kind {
            ConvKind::Dense => dense(self, x, out, origin, clamp),
            ConvKind::Depthwise => depthwise(self, x, out, origin, clamp),
        }
    }
}

/// A convolution with its fused output clamp.
#[derive(Debug)]
struct Stage {
    conv: Conv,
    clamp: Option<Clamp>,
}

/// An inverted-residual block (1×1 expand, depthwise, 1×1 project, optional residual add) run
/// one output row at a time. Layer by layer, the expanded activation (96 channels at 320×240,
/// 29 MB, for 640×480 input) goes out to memory and comes back for the depthwise pass, which
/// made the first blocks memory-bound: here each thread keeps the last `k` expanded rows in a
/// ring (about 370 KB there, inside L2), and only the block's input and output touch memory.
#[derive(Debug)]
struct Block {
    expand: Option<Stage>,
    dw: Stage,
    project: Stage,
    residual: bool,
}

impl Block {
    fn geometry(&self, h: usize, w: usize) -> Result<(usize, usize, (usize, usize))> {
        self.dw.conv.geometry(h, w)
    }

    fn apply(&self, x: &Hwc, out: &mut Hwc, (top, left): (usize, usize)) {
        let dw = &self.dw.conv;
        let (k, stride, ce) = (dw.k, dw.stride, dw.cin);
        let (xw, cin, wo, cout) = (x.w, x.c, out.w, out.c);
        debug_assert_eq!(self.project.conv.cout, cout);
        // Each chunk of output rows recomputes the `k - stride` expanded rows it shares with
        // the chunk above, so a few chunks per thread: enough to balance a noisy machine.
        let chunks = (rayon::current_num_threads() * 2)
            .min(out.h.div_ceil(8))
            .max(1);
        let rows_per = out.h.div_ceil(chunks);
        out.data
            .par_chunks_mut(rows_per * wo * cout)
            .enumerate()
            .for_each(|(ci, dst)| {
                SCRATCH.with_borrow_mut(|(ring, dwrow)| {
                    if self.expand.is_some() {
                        ring.resize(k * xw * ce, 0.0);
                    }
                    dwrow.resize(wo * ce, 0.0);
                    // Which input row each ring slot holds (row `iy` lives in slot `iy % k`).
                    let mut held = [usize::MAX; MAX_K];
                    for (r, drow) in dst.chunks_exact_mut(wo * cout).enumerate() {
                        let oy = ci * rows_per + r;
                        let (ky0, ky1) = taps(oy * stride, top, x.h, k);
                        let iys = oy * stride + ky0 - top..oy * stride + ky1 - top;
                        let rows = match &self.expand {
                            Some(e) => {
                                for iy in iys.clone() {
                                    if held[iy % k] != iy {
                                        let slot = &mut ring[iy % k * xw * ce..][..xw * ce];
                                        let src = &x.data[iy * xw * cin..][..xw * cin];
                                        pointwise(e, src, slot, None);
                                        held[iy % k] = iy;
                                    }
                                }
                                tap_rows(ring, xw * ce, iys, |iy| iy % k)
                            }
                            // Without an expand conv the block's input is the depthwise input.
                            None => tap_rows(&x.data, xw * ce, iys, |iy| iy),
                        };
                        dw_one_row(dw, &rows[..ky1 - ky0], ky0, xw, left, self.dw.clamp, dwrow);
                        let res = self.residual.then(|| &x.data[oy * xw * cin..][..xw * cin]);
                        pointwise(&self.project, dwrow, drow, res);
                    }
                })
            });
    }
}

thread_local! {
    /// Per-thread expanded-row ring and depthwise output row of [`Block::apply`], kept across
    /// calls so the pages are not faulted in again each frame.
    static SCRATCH: std::cell::RefCell<(Vec<f32>, Vec<f32>)> =
        const { std::cell::RefCell::new((Vec::new(), Vec::new())) };
}

/// A 1×1 stride-1 convolution of the pixels in `x` into `dst` (pixel-major), with bias, clamp
/// and an optional residual added after the clamp.
fn pointwise(st: &Stage, x: &[f32], dst: &mut [f32], res: Option<&[f32]>) {
    product(&st.conv, x, dst, st.clamp, res);
}

/// `dst = clamp(lhs × w + b) + res` for a group-1 convolution, `lhs` holding one row of
/// `k·k·cin` values (im2col order) per output pixel.
fn product(cv: &Conv, lhs: &[f32], dst: &mut [f32], clamp: Option<Clamp>, res: Option<&[f32]>) {
    let (kk, n) = (cv.w.len() / cv.cout, cv.cout);
    let m = dst.len() / n;
    assert!(
        lhs.len() == m * kk && dst.len() == m * n && res.is_none_or(|r| r.len() == m * n),
        "{m}x{kk}x{n} product: slices of {}, {}",
        lhs.len(),
        dst.len()
    );
    #[cfg(target_arch = "x86_64")]
    if !cv.packed.is_empty() && avx2_fma() {
        // SAFETY: the features were just detected; the lengths were checked above and
        // `packed` was built for this `kk`×`n`.
        let bounds = Clamp::bounds(clamp);
        unsafe { packed_avx2(m, kk, n, lhs, &cv.packed, &cv.bias16, bounds, res, dst) };
        return;
    }
    matmul(m, n, kk, lhs, &cv.w, dst);
    epilogue(dst, &cv.b, clamp, res);
}

/// Weights `[kk][n]` regrouped in panels of 16 output channels, `[n / 16][kk][16]` (the last
/// panel zero-padded), so [`packed_avx2`] reads each panel as one contiguous stream. Empty when
/// `n` is not a multiple of 8 (the kernel stores 8 or 16 lanes) and off x86-64 (no such kernel).
fn pack16(w: &[f32], kk: usize, n: usize) -> Vec<f32> {
    if !cfg!(target_arch = "x86_64") || !n.is_multiple_of(8) {
        return Vec::new();
    }
    let panels = n.div_ceil(16);
    let mut out = vec![0f32; panels * kk * 16];
    for (r, row) in w.chunks_exact(n).enumerate() {
        for (j, &v) in row.iter().enumerate() {
            out[((j / 16) * kk + r) * 16 + j % 16] = v;
        }
    }
    out
}

/// `dst = clamp(lhs × w + b) + res` with AVX2: 6 pixels × 16 output channels per tile (12
/// accumulators, started at the bias), the pixel values broadcast straight from `lhs` and the
/// clamp and residual applied before the one store. Replaces `gemm` plus a separate epilogue
/// pass: `gemm` repacks both operands on every call, which cost most at the small `k` (16–40)
/// and small `m` (one row of pixels) this network has.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn packed_avx2(
    m: usize,
    kk: usize,
    n: usize,
    lhs: &[f32],
    packed: &[f32],
    bias16: &[f32],
    clamp: (f32, f32),
    res: Option<&[f32]>,
    dst: &mut [f32],
) {
    let mut p = 0;
    while p < m {
        let rows = (m - p).min(6);
        for panel in 0..n.div_ceil(16) {
            let t = Tile {
                kk,
                n,
                lhs: &lhs[p * kk..(p + rows) * kk],
                w: &packed[panel * kk * 16..(panel + 1) * kk * 16],
                bias: &bias16[panel * 16..panel * 16 + 16],
                clamp,
                res: res.map(|r| &r[p * n..(p + rows) * n]),
                col: panel * 16,
            };
            let out = &mut dst[p * n..(p + rows) * n];
            // SAFETY: AVX2/FMA are enabled here; each slice holds `rows` rows.
            unsafe {
                match rows {
                    6 => tile_avx2::<6>(&t, out),
                    5 => tile_avx2::<5>(&t, out),
                    4 => tile_avx2::<4>(&t, out),
                    3 => tile_avx2::<3>(&t, out),
                    2 => tile_avx2::<2>(&t, out),
                    _ => tile_avx2::<1>(&t, out),
                }
            }
        }
        p += rows;
    }
}

/// One `MR`×16 tile of [`packed_avx2`]: rows of `lhs`, one weight panel, output columns
/// `col..col + 16` (or `+ 8` at the last panel of an `n` that is 8 mod 16).
#[cfg(target_arch = "x86_64")]
struct Tile<'a> {
    kk: usize,
    n: usize,
    lhs: &'a [f32],
    w: &'a [f32],
    bias: &'a [f32],
    clamp: (f32, f32),
    res: Option<&'a [f32]>,
    col: usize,
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn tile_avx2<const MR: usize>(t: &Tile, out: &mut [f32]) {
    use std::arch::x86_64::*;
    let (kk, n, col) = (t.kk, t.n, t.col);
    let wide = col + 16 <= n;
    debug_assert!(t.lhs.len() == MR * kk && out.len() == MR * n && t.w.len() == kk * 16);
    debug_assert!(col + 8 <= n && t.bias.len() == 16);
    // SAFETY (whole body): the slices have the lengths asserted above, and only the first 8
    // output lanes are touched when `wide` is false.
    unsafe {
        let (a, w) = (t.lhs.as_ptr(), t.w.as_ptr());
        let b = t.bias.as_ptr();
        let mut acc = [[_mm256_loadu_ps(b), _mm256_loadu_ps(b.add(8))]; MR];
        for k in 0..kk {
            let (w0, w1) = (
                _mm256_loadu_ps(w.add(k * 16)),
                _mm256_loadu_ps(w.add(k * 16 + 8)),
            );
            for (r, acc) in acc.iter_mut().enumerate() {
                let x = _mm256_broadcast_ss(&*a.add(r * kk + k));
                acc[0] = _mm256_fmadd_ps(x, w0, acc[0]);
                acc[1] = _mm256_fmadd_ps(x, w1, acc[1]);
            }
        }
        let (lo, hi) = (_mm256_set1_ps(t.clamp.0), _mm256_set1_ps(t.clamp.1));
        for (r, acc) in acc.iter().enumerate() {
            let o = out.as_mut_ptr().add(r * n + col);
            let mut v0 = _mm256_min_ps(_mm256_max_ps(acc[0], lo), hi);
            let mut v1 = _mm256_min_ps(_mm256_max_ps(acc[1], lo), hi);
            if let Some(res) = t.res {
                let q = res.as_ptr().add(r * n + col);
                v0 = _mm256_add_ps(v0, _mm256_loadu_ps(q));
                if wide {
                    v1 = _mm256_add_ps(v1, _mm256_loadu_ps(q.add(8)));
                }
            }
            _mm256_storeu_ps(o, v0);
            if wide {
                _mm256_storeu_ps(o.add(8), v1);
            }
        }
    }
}

/// `dst = lhs × rhs` for row-major `m×k` and `k×n` matrices.
fn matmul(m: usize, n: usize, k: usize, lhs: &[f32], rhs: &[f32], dst: &mut [f32]) {
    assert!(
        lhs.len() == m * k && rhs.len() == k * n && dst.len() == m * n,
        "matmul {m}x{k}x{n}: slices of {}, {}, {}",
        lhs.len(),
        rhs.len(),
        dst.len()
    );
    // SAFETY: the three slices have exactly the lengths of the row-major shapes given.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            false,
            lhs.as_ptr(),
            1,
            k as isize,
            rhs.as_ptr(),
            1,
            n as isize,
            0.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// Padding rule of a convolution: TF "SAME" (extra row/column at the end) or explicit.
#[derive(Debug, Clone, Copy)]
enum Pads {
    SameUpper,
    /// `[top, left, bottom, right]`, ONNX's `pads` order.
    Explicit([usize; 4]),
}

impl Pads {
    /// Output size along `axis` (0: rows, 1: columns) and the padding before it.
    fn resolve(self, axis: usize, size: usize, k: usize, stride: usize) -> Result<(usize, usize)> {
        match self {
            Pads::SameUpper => {
                let out = size.div_ceil(stride);
                let total = ((out - 1) * stride + k).saturating_sub(size);
                Ok((out, total / 2))
            }
            Pads::Explicit(p) => {
                let span = size + p[axis] + p[axis + 2];
                ensure!(
                    span >= k,
                    "{size} pixels (padded {span}) under a {k}-wide kernel"
                );
                Ok(((span - k) / stride + 1, p[axis]))
            }
        }
    }
}

#[derive(Debug)]
struct Layer {
    name: String,
    op: Op,
    inputs: Vec<usize>,
    output: usize,
    clamp: Option<Clamp>,
}

/// Most values the buffer pool keeps (256 MB), so a process that saw many input sizes does not
/// keep buffers for each.
const POOL_MAX_VALUES: usize = 64 << 20;

/// The c3/c4 part of the backbone graph, ready to run.
pub struct NativeC4 {
    layers: Vec<Layer>,
    /// Slot of the image and of the two outputs.
    input: usize,
    c3: usize,
    c4: usize,
    slots: usize,
    /// After which layer each slot is last read (freed then).
    last_use: Vec<usize>,
    /// Freed activation buffers, reused by later layers and calls (page faults on fresh
    /// 30 MB buffers cost several ms per frame).
    pool: Mutex<Vec<Vec<f32>>>,
}

impl NativeC4 {
    pub fn from_file(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        Self::from_onnx(&bytes).with_context(|| format!("{}: native c3/c4 plan", path.display()))
    }

    pub fn from_onnx(bytes: &[u8]) -> Result<Self> {
        let model = pb::ModelProto::decode(bytes).context("not an ONNX model")?;
        let graph = model.graph.context("ONNX model has no graph")?;
        let inits: HashMap<&str, &pb::TensorProto> = graph
            .initializer
            .iter()
            .map(|t| (t.name.as_str(), t))
            .collect();
        let input_name = graph
            .input
            .iter()
            .map(|i| i.name.as_str())
            .find(|n| !inits.contains_key(n))
            .context("graph has no image input")?;
        // Nodes needed for c3 and c4 (walked back from them).
        let producer: HashMap<&str, usize> = graph
            .node
            .iter()
            .enumerate()
            .flat_map(|(i, n)| n.output.iter().map(move |o| (o.as_str(), i)))
            .collect();
        let mut needed = HashSet::new();
        let mut stack: Vec<&str> = vec!["c3", "c4"];
        while let Some(t) = stack.pop() {
            if t == input_name || inits.contains_key(t) {
                continue;
            }
            let &i = producer
                .get(t)
                .with_context(|| format!("no node produces `{t}`"))?;
            if needed.insert(i) {
                stack.extend(graph.node[i].input.iter().map(|s| s.as_str()));
            }
        }
        let mut slot_of: HashMap<String, usize> = HashMap::new();
        slot_of.insert(input_name.to_string(), 0);
        let mut layers: Vec<Layer> = Vec::new();
        for (i, node) in graph.node.iter().enumerate() {
            if !needed.contains(&i) {
                continue;
            }
            let name = format!("{} ({})", node.name, node.op_type);
            let act_inputs: Vec<&str> = node
                .input
                .iter()
                .map(|s| s.as_str())
                .filter(|s| !inits.contains_key(s))
                .collect();
            let inputs = act_inputs
                .iter()
                .map(|s| {
                    slot_of
                        .get(*s)
                        .copied()
                        .with_context(|| format!("{name}: input `{s}` is not computed before it"))
                })
                .collect::<Result<Vec<_>>>()?;
            let out = node
                .output
                .first()
                .with_context(|| format!("{name}: no output"))?;
            let slot = slot_of.len();
            slot_of.insert(out.clone(), slot);
            let op = match node.op_type.as_str() {
                "Conv" => conv(node, &inits).with_context(|| name.clone())?,
                "Add" => {
                    ensure!(inputs.len() == 2, "{name}: {} inputs", inputs.len());
                    Op::Add
                }
                "Clip" => {
                    let scalar = |k: usize| -> Result<f32> {
                        let n = node
                            .input
                            .get(k)
                            .with_context(|| format!("{name}: no input {k}"))?;
                        let t = inits
                            .get(n.as_str())
                            .with_context(|| format!("{name}: bound `{n}` is not a constant"))?;
                        let v = floats(t)?;
                        ensure!(v.len() == 1, "{name}: bound `{n}` has {} values", v.len());
                        Ok(v[0])
                    };
                    Op::Clip(Clamp {
                        lo: scalar(1)?,
                        hi: scalar(2)?,
                    })
                }
                other => bail!("{name}: op {other} is not supported by the native runner"),
            };
            ensure!(
                inputs.len() == if matches!(op, Op::Add) { 2 } else { 1 },
                "{name}: {} activation inputs",
                inputs.len()
            );
            layers.push(Layer {
                name,
                op,
                inputs,
                output: slot,
                clamp: None,
            });
        }
        let slots = slot_of.len();
        let c3 = *slot_of.get("c3").context("no c3")?;
        let c4 = *slot_of.get("c4").context("no c4")?;
        // Fuse a Clip into the convolution before it when nothing else reads the conv's output.
        let mut readers = vec![0usize; slots];
        for l in &layers {
            for &i in &l.inputs {
                readers[i] += 1;
            }
        }
        let mut fused: Vec<Layer> = Vec::with_capacity(layers.len());
        let mut alias: HashMap<usize, usize> = HashMap::new();
        for mut l in layers {
            for i in &mut l.inputs {
                if let Some(&a) = alias.get(i) {
                    *i = a;
                }
            }
            if let (Op::Clip(c), Some(prev)) = (&l.op, fused.last_mut()) {
                let conv_out = l.inputs[0];
                if prev.output == conv_out
                    && readers[conv_out] == 1
                    && prev.clamp.is_none()
                    && conv_out != c3
                    && conv_out != c4
                    && matches!(prev.op, Op::Conv(_))
                {
                    prev.clamp = Some(*c);
                    alias.insert(l.output, conv_out);
                    continue;
                }
            }
            fused.push(l);
        }
        let c3 = alias.get(&c3).copied().unwrap_or(c3);
        let c4 = alias.get(&c4).copied().unwrap_or(c4);
        let fused = fuse_blocks(fused, &[c3, c4], slots);
        let mut last_use = vec![0usize; slots];
        for (i, l) in fused.iter().enumerate() {
            for &s in &l.inputs {
                last_use[s] = i;
            }
        }
        last_use[c3] = usize::MAX;
        last_use[c4] = usize::MAX;
        Ok(Self {
            layers: fused,
            input: 0,
            c3,
            c4,
            slots,
            last_use,
            pool: Mutex::new(Vec::new()),
        })
    }

    /// c3 and c4 of an image given as normalised, padded HWC values (3 channels).
    pub fn run(&self, image: Hwc) -> Result<(Hwc, Hwc)> {
        self.run_with(image, None)
    }

    /// [`Self::run`], also timing each layer (for `cargo bench --bench backbone`'s split).
    pub fn run_profiled(&self, image: Hwc) -> Result<(Hwc, Hwc, Vec<LayerTime>)> {
        let mut times = Vec::with_capacity(self.layers.len());
        let (c3, c4) = self.run_with(image, Some(&mut times))?;
        Ok((c3, c4, times))
    }

    fn run_with(&self, image: Hwc, mut times: Option<&mut Vec<LayerTime>>) -> Result<(Hwc, Hwc)> {
        ensure!(image.c == 3, "image has {} channels, expected 3", image.c);
        ensure!(
            image.data.len() == image.h * image.w * 3,
            "image buffer of {} values for {}×{}×3",
            image.data.len(),
            image.h,
            image.w
        );
        let mut vals: Vec<Option<Hwc>> = (0..self.slots).map(|_| None).collect();
        vals[self.input] = Some(image);
        for (li, l) in self.layers.iter().enumerate() {
            let start = times.is_some().then(std::time::Instant::now);
            let get = |s: usize| -> Result<&Hwc> {
                vals[s]
                    .as_ref()
                    .with_context(|| format!("{}: input freed or missing", l.name))
            };
            let out = match &l.op {
                Op::Conv(cv) => {
                    let x = get(l.inputs[0])?;
                    ensure!(
                        x.c == cv.cin,
                        "{}: {} channels in, expected {}",
                        l.name,
                        x.c,
                        cv.cin
                    );
                    let (ho, wo, origin) = cv.geometry(x.h, x.w).context(l.name.clone())?;
                    let mut out = self.buffer(ho, wo, cv.cout);
                    cv.apply(x, &mut out, origin, l.clamp);
                    out
                }
                Op::Block(b) => {
                    let x = get(l.inputs[0])?;
                    let cin = b.expand.as_ref().unwrap_or(&b.dw).conv.cin;
                    ensure!(
                        x.c == cin,
                        "{}: {} channels in, expected {cin}",
                        l.name,
                        x.c
                    );
                    let (ho, wo, origin) = b.geometry(x.h, x.w).context(l.name.clone())?;
                    let cout = b.project.conv.cout;
                    ensure!(
                        !b.residual || (ho, wo, cout) == (x.h, x.w, x.c),
                        "{}: residual of {:?} onto {:?}",
                        l.name,
                        (x.h, x.w, x.c),
                        (ho, wo, cout)
                    );
                    let mut out = self.buffer(ho, wo, cout);
                    b.apply(x, &mut out, origin);
                    out
                }
                Op::Add => {
                    let (a, b) = (get(l.inputs[0])?, get(l.inputs[1])?);
                    ensure!(
                        (a.h, a.w, a.c) == (b.h, b.w, b.c),
                        "{}: shapes {:?} and {:?}",
                        l.name,
                        (a.h, a.w, a.c),
                        (b.h, b.w, b.c)
                    );
                    let mut out = self.buffer(a.h, a.w, a.c);
                    out.data
                        .par_chunks_mut(1 << 14)
                        .zip(a.data.par_chunks(1 << 14))
                        .zip(b.data.par_chunks(1 << 14))
                        .for_each(|((o, a), b)| {
                            for ((o, a), b) in o.iter_mut().zip(a).zip(b) {
                                *o = a + b;
                            }
                        });
                    out
                }
                Op::Clip(c) => {
                    let x = get(l.inputs[0])?;
                    let mut out = self.buffer(x.h, x.w, x.c);
                    for (o, v) in out.data.iter_mut().zip(&x.data) {
                        *o = v.clamp(c.lo, c.hi);
                    }
                    out
                }
            };
            if let (Some(t), Some(start)) = (times.as_deref_mut(), start) {
                t.push(LayerTime {
                    name: l.name.clone(),
                    kind: l.op.kind(),
                    ms: start.elapsed().as_secs_f64() * 1e3,
                });
            }
            vals[l.output] = Some(out);
            for &s in &l.inputs {
                if self.last_use[s] == li
                    && let Some(v) = vals[s].take()
                {
                    self.recycle(v.data);
                }
            }
        }
        let c3 = vals[self.c3].take().context("c3 was not computed")?;
        let c4 = vals[self.c4].take().context("c4 was not computed")?;
        for v in vals.into_iter().flatten() {
            self.recycle(v.data);
        }
        Ok((c3, c4))
    }

    fn buffer(&self, h: usize, w: usize, c: usize) -> Hwc {
        let n = h * w * c;
        let mut data = self
            .pool
            .lock()
            .ok()
            .and_then(|mut p| {
                // The smallest buffer that fits, so the big ones stay for the big layers.
                let (i, _) = p
                    .iter()
                    .enumerate()
                    .filter(|(_, b)| b.capacity() >= n)
                    .min_by_key(|(_, b)| b.capacity())?;
                Some(p.swap_remove(i))
            })
            .unwrap_or_default();
        // Every element is written by the layer, so a reused buffer keeps its old values until
        // then (no fill pass); only growth within the old capacity is zero-filled.
        if data.len() >= n {
            data.truncate(n);
        } else {
            data.resize(n, 0.0);
        }
        Hwc { h, w, c, data }
    }

    fn recycle(&self, data: Vec<f32>) {
        if let Ok(mut p) = self.pool.lock() {
            let held: usize = p.iter().map(|b| b.capacity()).sum();
            if p.len() < 32 && held + data.capacity() <= POOL_MAX_VALUES {
                p.push(data);
            }
        }
    }
}

/// Each run of (1×1 expand →) depthwise → 1×1 project (→ Add of the block's input) whose
/// intermediate outputs have no other reader becomes one [`Op::Block`]; `keep` are slots read
/// from outside (c3, c4).
fn fuse_blocks(layers: Vec<Layer>, keep: &[usize], slots: usize) -> Vec<Layer> {
    let mut readers = vec![0usize; slots];
    for l in &layers {
        for &i in &l.inputs {
            readers[i] += 1;
        }
    }
    let private = |s: usize| readers[s] == 1 && !keep.contains(&s);
    let pointwise = |l: &Layer| {
        matches!(&l.op, Op::Conv(c) if c.kind == ConvKind::Dense && c.k == 1 && c.stride == 1
            && matches!(c.pads, Pads::SameUpper | Pads::Explicit([0, 0, 0, 0])))
    };
    let depthwise = |l: &Layer| matches!(&l.op, Op::Conv(c) if c.kind == ConvKind::Depthwise);
    // Whether `b` reads only `a`'s output, which nothing else reads.
    let feeds = |a: &Layer, b: &Layer| b.inputs == [a.output] && private(a.output);
    let mut ls: Vec<Option<Layer>> = layers.into_iter().map(Some).collect();
    let mut out = Vec::with_capacity(ls.len());
    let mut i = 0;
    while i < ls.len() {
        let at = |j: usize| ls.get(j).and_then(Option::as_ref);
        // The block starting at layer `i`, if any: its depthwise layer, input slot, residual.
        let found = (|| {
            let d = match (at(i)?, at(i + 1)) {
                (e, Some(d)) if pointwise(e) && depthwise(d) && feeds(e, d) => i + 1,
                (d, _) if depthwise(d) => i,
                _ => return None,
            };
            let (dl, pl) = (at(d)?, at(d + 1)?);
            if !(pointwise(pl) && feeds(dl, pl)) {
                return None;
            }
            let x = at(i)?.inputs[0];
            let residual = at(d + 2).is_some_and(|a| {
                matches!(a.op, Op::Add)
                    && private(pl.output)
                    && (a.inputs == [pl.output, x] || a.inputs == [x, pl.output])
            });
            Some((d, x, residual))
        })();
        let Some((d, x, residual)) = found else {
            out.extend(ls[i].take());
            i += 1;
            continue;
        };
        let last = d + 1 + usize::from(residual);
        let taken: Vec<Layer> = (i..=last).filter_map(|j| ls[j].take()).collect();
        let name = taken
            .iter()
            .map(|l| l.name.split(' ').next().unwrap_or(""))
            .collect::<Vec<_>>()
            .join("+");
        let output = taken.last().map_or(usize::MAX, |l| l.output);
        let mut stages = taken.into_iter().filter_map(|l| match l.op {
            Op::Conv(conv) => Some(Stage {
                conv,
                clamp: l.clamp,
            }),
            _ => None,
        });
        let expand = if d > i { stages.next() } else { None };
        if let (Some(dw), Some(project)) = (stages.next(), stages.next()) {
            out.push(Layer {
                name: format!("{name} (block)"),
                op: Op::Block(Box::new(Block {
                    expand,
                    dw,
                    project,
                    residual,
                })),
                inputs: vec![x],
                output,
                clamp: None,
            });
        }
        i = last + 1;
    }
    out
}

/// `img` at the top-left of a `pw`×`ph` channels-last image, `f` applied to each value, zeros
/// elsewhere (right/bottom padding): the layout [`NativeC4::run`] takes, as
/// `imgops::nchw_padded` makes tract's.
pub fn image_hwc(img: &RgbImage, pw: usize, ph: usize, f: impl Fn(u8) -> f32) -> Hwc {
    let mut data = vec![0f32; pw * ph * 3];
    let (w, h) = (img.width() as usize, img.height() as usize);
    let raw = img.as_raw();
    for y in 0..h.min(ph) {
        let src = &raw[y * w * 3..(y * w + w.min(pw)) * 3];
        let dst = &mut data[y * pw * 3..(y * pw + w.min(pw)) * 3];
        for (d, &s) in dst.iter_mut().zip(src) {
            *d = f(s);
        }
    }
    Hwc {
        h: ph,
        w: pw,
        c: 3,
        data,
    }
}

fn floats(t: &pb::TensorProto) -> Result<Vec<f32>> {
    ensure!(
        t.data_type == pb::tensor_proto::DataType::Float as i32,
        "initializer `{}` is not f32",
        t.name
    );
    if !t.raw_data.is_empty() {
        ensure!(
            t.raw_data.len().is_multiple_of(4),
            "initializer `{}`: {} raw bytes",
            t.name,
            t.raw_data.len()
        );
        Ok(t.raw_data
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect())
    } else {
        Ok(t.float_data.clone())
    }
}

fn attr<'a>(node: &'a pb::NodeProto, name: &str) -> Option<&'a pb::AttributeProto> {
    node.attribute.iter().find(|a| a.name == name)
}

fn conv(node: &pb::NodeProto, inits: &HashMap<&str, &pb::TensorProto>) -> Result<Op> {
    let wname = node.input.get(1).context("no weight input")?;
    let wt = inits
        .get(wname.as_str())
        .with_context(|| format!("weight `{wname}` is not a constant"))?;
    let w = floats(wt)?;
    let dims: Vec<usize> = wt.dims.iter().map(|&d| d.max(0) as usize).collect();
    ensure!(dims.len() == 4, "weight of rank {}", dims.len());
    let (cout, cin_g, kh, kw) = (dims[0], dims[1], dims[2], dims[3]);
    ensure!(
        w.len() == cout * cin_g * kh * kw,
        "weight has {} values for {dims:?}",
        w.len()
    );
    ensure!(kh == kw, "non-square kernel {kh}×{kw}");
    let b = match node.input.get(2) {
        Some(n) if !n.is_empty() => {
            let t = inits
                .get(n.as_str())
                .with_context(|| format!("bias `{n}` is not a constant"))?;
            let b = floats(t)?;
            ensure!(
                b.len() == cout,
                "bias has {} values for {cout} channels",
                b.len()
            );
            b
        }
        _ => vec![0.0; cout],
    };
    let ints = |n: &str| attr(node, n).map(|a| a.ints.clone());
    let strides = ints("strides").unwrap_or_else(|| vec![1, 1]);
    ensure!(
        strides.len() == 2 && strides[0] == strides[1] && strides[0] >= 1,
        "strides {strides:?}"
    );
    let stride = strides[0] as usize;
    if let Some(d) = ints("dilations") {
        ensure!(
            d.iter().all(|&v| v == 1),
            "dilations {d:?} are not supported"
        );
    }
    let group = attr(node, "group").map(|a| a.i).unwrap_or(1).max(1) as usize;
    let auto_pad = attr(node, "auto_pad")
        .map(|a| String::from_utf8_lossy(&a.s).into_owned())
        .unwrap_or_else(|| "NOTSET".into());
    let pads = match auto_pad.as_str() {
        "SAME_UPPER" => Pads::SameUpper,
        "NOTSET" => {
            let p = ints("pads").unwrap_or_else(|| vec![0; 4]);
            ensure!(p.len() == 4 && p.iter().all(|&v| v >= 0), "pads {p:?}");
            Pads::Explicit([p[0] as usize, p[1] as usize, p[2] as usize, p[3] as usize])
        }
        other => bail!("auto_pad {other} is not supported"),
    };
    let k = kh;
    if group == 1 {
        // [cout][ci][ky][kx] → [(ky, kx, ci)][cout]
        let kk = k * k * cin_g;
        let mut wr = vec![0f32; kk * cout];
        for o in 0..cout {
            for ci in 0..cin_g {
                for ky in 0..k {
                    for kx in 0..k {
                        let src = ((o * cin_g + ci) * k + ky) * k + kx;
                        let row = (ky * k + kx) * cin_g + ci;
                        wr[row * cout + o] = w[src];
                    }
                }
            }
        }
        let packed = pack16(&wr, kk, cout);
        let mut bias16 = b.clone();
        bias16.resize(cout.div_ceil(16) * 16, 0.0);
        Ok(Op::Conv(Conv {
            kind: ConvKind::Dense,
            k,
            stride,
            cin: cin_g,
            cout,
            w: wr,
            b,
            pads,
            packed,
            bias16,
        }))
    } else {
        ensure!(
            group == cout && cin_g == 1,
            "grouped convolution with {group} groups of {cin_g} inputs is not supported"
        );
        ensure!(
            k <= MAX_K,
            "depthwise kernel {k}×{k} (the native runner takes up to {MAX_K}×{MAX_K})"
        );
        let c = cout;
        let mut wr = vec![0f32; k * k * c];
        for ch in 0..c {
            for t in 0..k * k {
                wr[t * c + ch] = w[ch * k * k + t];
            }
        }
        Ok(Op::Conv(Conv {
            kind: ConvKind::Depthwise,
            k,
            stride,
            cin: c,
            cout: c,
            w: wr,
            b,
            pads,
            packed: Vec::new(),
            bias16: Vec::new(),
        }))
    }
}

/// Rows of output pixels per gemm block: the block's output stays in L2 for the epilogue
/// (measured on 640×480, one thread: 16K values per block 78 ms, 64K 75, 256K 74, unblocked 81).
fn block_rows(k: usize, n: usize) -> usize {
    ((128 * 1024) / k.max(n)).clamp(32, 4096) / 16 * 16
}

fn dense(cv: &Conv, x: &Hwc, out: &mut Hwc, (top, left): (usize, usize), clamp: Option<Clamp>) {
    let (k, stride) = (cv.k, cv.stride);
    let (cin, cout, wo) = (x.c, out.c, out.w);
    let kk = k * k * cin;
    let direct = k == 1 && stride == 1 && top == 0 && left == 0;
    let rows = block_rows(kk, cout);
    out.data
        .par_chunks_mut(rows * cout)
        .enumerate()
        .for_each(|(bi, dst)| {
            let m = dst.len() / cout;
            let p0 = bi * rows;
            let cols;
            let lhs: &[f32] = if direct {
                &x.data[p0 * cin..(p0 + m) * cin]
            } else {
                cols = im2col(x, p0, m, wo, k, stride, top, left);
                &cols
            };
            product(cv, lhs, dst, clamp, None);
        });
}

#[allow(clippy::too_many_arguments)]
fn im2col(
    x: &Hwc,
    p0: usize,
    m: usize,
    wo: usize,
    k: usize,
    stride: usize,
    top: usize,
    left: usize,
) -> Vec<f32> {
    let cin = x.c;
    let kk = k * k * cin;
    let mut cols = vec![0f32; m * kk];
    for (r, row) in cols.chunks_exact_mut(kk).enumerate() {
        let (oy, ox) = ((p0 + r) / wo, (p0 + r) % wo);
        for ky in 0..k {
            let iy = (oy * stride + ky) as isize - top as isize;
            if iy < 0 || iy >= x.h as isize {
                continue;
            }
            for kx in 0..k {
                let ix = (ox * stride + kx) as isize - left as isize;
                if ix < 0 || ix >= x.w as isize {
                    continue;
                }
                let src = (iy as usize * x.w + ix as usize) * cin;
                let d = (ky * k + kx) * cin;
                row[d..d + cin].copy_from_slice(&x.data[src..src + cin]);
            }
        }
    }
    cols
}

fn epilogue(dst: &mut [f32], b: &[f32], clamp: Option<Clamp>, res: Option<&[f32]>) {
    let (lo, hi) = Clamp::bounds(clamp);
    match res {
        Some(r) => dst
            .chunks_exact_mut(b.len())
            .zip(r.chunks_exact(b.len()))
            .for_each(|(px, r)| {
                for ((v, &bb), &r) in px.iter_mut().zip(b).zip(r) {
                    *v = (*v + bb).clamp(lo, hi) + r;
                }
            }),
        None => dst.chunks_exact_mut(b.len()).for_each(|px| {
            for (v, &bb) in px.iter_mut().zip(b) {
                *v = (*v + bb).clamp(lo, hi);
            }
        }),
    }
}

fn depthwise(cv: &Conv, x: &Hwc, out: &mut Hwc, (top, left): (usize, usize), clamp: Option<Clamp>) {
    let (k, stride, c) = (cv.k, cv.stride, x.c);
    out.data
        .par_chunks_mut(out.w * c)
        .enumerate()
        .for_each(|(oy, row)| {
            let (ky0, ky1) = taps(oy * stride, top, x.h, k);
            let iys = oy * stride + ky0 - top..oy * stride + ky1 - top;
            let rows = tap_rows(&x.data, x.w * c, iys, |iy| iy);
            dw_one_row(cv, &rows[..ky1 - ky0], ky0, x.w, left, clamp, row);
        });
}

/// Tests set this to run the portable kernels (the ones other targets use) on an AVX2 machine.
#[cfg(test)]
static PORTABLE_ONLY: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Whether the AVX2+FMA kernels may run.
#[cfg(target_arch = "x86_64")]
fn avx2_fma() -> bool {
    #[cfg(test)]
    if PORTABLE_ONLY.load(std::sync::atomic::Ordering::Relaxed) {
        return false;
    }
    std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
}

/// Largest kernel the depthwise row kernels take (EfficientNet-Lite uses 3 and 5).
const MAX_K: usize = 7;

/// The kernel taps `ky0..ky1` that fall inside `0..size` for an output whose first tap is at
/// `base - pad`.
fn taps(base: usize, pad: usize, size: usize, k: usize) -> (usize, usize) {
    let t0 = pad.saturating_sub(base);
    let t1 = (size + pad).saturating_sub(base).min(k);
    (t0, t1.max(t0))
}

/// Input rows `iys` (at most [`MAX_K`]) as slices of `row_len` values, row `iy` stored at
/// `src[slot(iy) * row_len..]`: the `rows` a [`DwRow`] reads.
fn tap_rows(
    src: &[f32],
    row_len: usize,
    iys: std::ops::Range<usize>,
    slot: impl Fn(usize) -> usize,
) -> [&[f32]; MAX_K] {
    let mut rows: [&[f32]; MAX_K] = [&[]; MAX_K];
    for (r, iy) in rows.iter_mut().zip(iys) {
        *r = &src[slot(iy) * row_len..][..row_len];
    }
    rows
}

/// One depthwise output row from the input rows under taps `ky0..ky0 + rows.len()`.
fn dw_one_row(
    cv: &Conv,
    rows: &[&[f32]],
    ky0: usize,
    xw: usize,
    left: usize,
    clamp: Option<Clamp>,
    out: &mut [f32],
) {
    let (lo, hi) = Clamp::bounds(clamp);
    let args = DwRow {
        rows,
        ky0,
        xw,
        c: cv.cin,
        left,
        k: cv.k,
        stride: cv.stride,
        w: &cv.w,
        b: &cv.b,
        lo,
        hi,
    };
    #[cfg(target_arch = "x86_64")]
    if avx2_fma() {
        // SAFETY: the features were just detected.
        unsafe { dw_row_avx2(&args, out) };
        return;
    }
    // Without FMA hardware `mul_add` is a slow libm call: multiply, then add.
    dw_row::<{ cfg!(target_arch = "aarch64") }, false>(&args, out);
}

struct DwRow<'a> {
    /// Input rows under taps `ky0..ky0 + rows.len()` (rows in the padding are left out), each
    /// `xw × c` values.
    rows: &'a [&'a [f32]],
    ky0: usize,
    xw: usize,
    c: usize,
    left: usize,
    k: usize,
    stride: usize,
    w: &'a [f32],
    b: &'a [f32],
    lo: f32,
    hi: f32,
}

/// The same loop compiled for AVX2+FMA (the portable build targets SSE2 only).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn dw_row_avx2(a: &DwRow, row: &mut [f32]) {
    dw_row::<true, true>(a, row)
}

#[inline(always)]
fn madd<const FMA: bool>(x: f32, w: f32, acc: f32) -> f32 {
    if FMA { x.mul_add(w, acc) } else { acc + x * w }
}

/// One output row. For each pixel, a block of channels accumulates over the taps in registers
/// (32 channels = 4 AVX vectors, so 4 independent FMA chains hide the FMA latency; one chain of
/// 8 ran at a quarter of the speed), then bias and clamp; 16/8/1-wide blocks take the rest.
#[inline(always)]
fn dw_row<const FMA: bool, const AVX2: bool>(a: &DwRow, row: &mut [f32]) {
    let c = a.c;
    let wo = row.len() / c;
    assert!(
        a.rows.iter().all(|r| r.len() == a.xw * c) && a.w.len() == a.k * a.k * c && a.b.len() == c,
        "depthwise row: input rows, weights or bias of the wrong length"
    );
    // Pixels whose taps all fall inside the row: these go 4 at a time, sharing each weight load.
    let first = a.left.div_ceil(a.stride);
    let last = (a.xw + a.left).checked_sub(a.k).map(|v| v / a.stride); // inclusive
    let mut ox = 0;
    while ox < wo {
        if c.is_multiple_of(16) && ox >= first && last.is_some_and(|l| ox + 3 <= l) {
            let quad = &mut row[ox * c..(ox + 4) * c];
            for ch in (0..c).step_by(16) {
                #[cfg(target_arch = "x86_64")]
                if AVX2 {
                    // SAFETY: AVX2 and FMA were detected by the caller; the four pixels'
                    // taps are inside the rows (`first..=last`), and the lengths were checked
                    // above.
                    unsafe { dw_quad_avx2(a, ox, ch, quad) };
                    continue;
                }
                dw_quad::<FMA>(a, ox, ch, quad);
            }
            ox += 4;
            continue;
        }
        let px = &mut row[ox * c..(ox + 1) * c];
        let taps = taps(ox * a.stride, a.left, a.xw, a.k);
        let mut ch = 0;
        while ch + 32 <= c {
            dw_block::<FMA, 32>(a, ox, taps, ch, &mut px[ch..ch + 32]);
            ch += 32;
        }
        if ch + 16 <= c {
            dw_block::<FMA, 16>(a, ox, taps, ch, &mut px[ch..ch + 16]);
            ch += 16;
        }
        if ch + 8 <= c {
            dw_block::<FMA, 8>(a, ox, taps, ch, &mut px[ch..ch + 8]);
            ch += 8;
        }
        while ch < c {
            dw_block::<FMA, 1>(a, ox, taps, ch, &mut px[ch..ch + 1]);
            ch += 1;
        }
        ox += 1;
    }
}

/// Four neighbouring interior pixels × 16 channels: 8 accumulators, and each tap's weights
/// are loaded once for the four pixels (640×480 on 2 threads: 62.9 → 56.1 ms for the whole
/// c4 cut, alternating runs; no change on one thread).
#[inline(always)]
fn dw_quad<const FMA: bool>(a: &DwRow, ox: usize, ch: usize, out: &mut [f32]) {
    let (c, k) = (a.c, a.k);
    let bias: &[f32; 16] = a.b[ch..ch + 16].try_into().unwrap_or(&[0.0; 16]);
    let mut acc = [*bias; 4];
    for (j, src) in a.rows.iter().enumerate() {
        let ky = a.ky0 + j;
        for kx in 0..k {
            let t = (ky * k + kx) * c + ch;
            let ws: &[f32; 16] = a.w[t..t + 16].try_into().unwrap_or(&[0.0; 16]);
            for (p, acc) in acc.iter_mut().enumerate() {
                let s = ((ox + p) * a.stride + kx - a.left) * c + ch;
                let xs: &[f32; 16] = src[s..s + 16].try_into().unwrap_or(&[0.0; 16]);
                for l in 0..16 {
                    acc[l] = madd::<FMA>(xs[l], ws[l], acc[l]);
                }
            }
        }
    }
    for (p, acc) in acc.iter().enumerate() {
        for l in 0..16 {
            out[p * c + ch + l] = acc[l].clamp(a.lo, a.hi);
        }
    }
}

/// [`dw_quad`] in AVX2 intrinsics: the portable form, auto-vectorised, spilled its eight
/// accumulators to the stack and kept a bounds check per load.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn dw_quad_avx2(a: &DwRow, ox: usize, ch: usize, out: &mut [f32]) {
    use std::arch::x86_64::*;
    let (c, k, st) = (a.c, a.k, a.stride);
    debug_assert!(ch + 16 <= c && out.len() >= 4 * c && ox * st >= a.left);
    debug_assert!(((ox + 3) * st + k - a.left) * c <= a.xw * c);
    // SAFETY (whole body): the caller guarantees every offset below is inside its slice.
    unsafe {
        let b = a.b.as_ptr().add(ch);
        let mut acc = [[_mm256_loadu_ps(b), _mm256_loadu_ps(b.add(8))]; 4];
        for (j, src) in a.rows.iter().enumerate() {
            let w = a.w.as_ptr().add((a.ky0 + j) * k * c + ch);
            let x = src.as_ptr().add((ox * st - a.left) * c + ch);
            for kx in 0..k {
                let (w0, w1) = (
                    _mm256_loadu_ps(w.add(kx * c)),
                    _mm256_loadu_ps(w.add(kx * c + 8)),
                );
                for (p, acc) in acc.iter_mut().enumerate() {
                    let xp = x.add((p * st + kx) * c);
                    acc[0] = _mm256_fmadd_ps(_mm256_loadu_ps(xp), w0, acc[0]);
                    acc[1] = _mm256_fmadd_ps(_mm256_loadu_ps(xp.add(8)), w1, acc[1]);
                }
            }
        }
        let (lo, hi) = (_mm256_set1_ps(a.lo), _mm256_set1_ps(a.hi));
        for (p, acc) in acc.iter().enumerate() {
            let o = out.as_mut_ptr().add(p * c + ch);
            _mm256_storeu_ps(o, _mm256_min_ps(_mm256_max_ps(acc[0], lo), hi));
            _mm256_storeu_ps(o.add(8), _mm256_min_ps(_mm256_max_ps(acc[1], lo), hi));
        }
    }
}

#[inline(always)]
fn dw_block<const FMA: bool, const N: usize>(
    a: &DwRow,
    ox: usize,
    (kx0, kx1): (usize, usize),
    ch: usize,
    out: &mut [f32],
) {
    let (c, k) = (a.c, a.k);
    let mut acc = [0f32; N];
    acc.copy_from_slice(&a.b[ch..ch + N]);
    for (j, src) in a.rows.iter().enumerate() {
        let ky = a.ky0 + j;
        for kx in kx0..kx1 {
            let s = (ox * a.stride + kx - a.left) * c + ch;
            let t = (ky * k + kx) * c + ch;
            let xs: &[f32; N] = src[s..s + N].try_into().unwrap_or(&[0.0; N]);
            let ws: &[f32; N] = a.w[t..t + N].try_into().unwrap_or(&[0.0; N]);
            for l in 0..N {
                acc[l] = madd::<FMA>(xs[l], ws[l], acc[l]);
            }
        }
    }
    for l in 0..N {
        out[l] = acc[l].clamp(a.lo, a.hi);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn random(h: usize, w: usize, c: usize, seed: u64) -> Hwc {
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let data = (0..h * w * c)
            .map(|_| r.random_range(-1.0f32..1.0))
            .collect();
        Hwc { h, w, c, data }
    }

    /// Direct convolution from ONNX-layout weights `[cout][cin/groups][k][k]`.
    #[allow(clippy::too_many_arguments)]
    fn naive(
        x: &Hwc,
        w: &[f32],
        b: &[f32],
        cout: usize,
        groups: usize,
        k: usize,
        stride: usize,
        (ho, wo, top, left): (usize, usize, usize, usize),
    ) -> Vec<f32> {
        let cin_g = x.c / groups;
        let per_g = cout / groups;
        let mut out = vec![0f32; ho * wo * cout];
        for oy in 0..ho {
            for ox in 0..wo {
                for o in 0..cout {
                    let g = o / per_g;
                    let mut acc = b[o] as f64;
                    for ci in 0..cin_g {
                        for ky in 0..k {
                            for kx in 0..k {
                                let iy = (oy * stride + ky) as isize - top as isize;
                                let ix = (ox * stride + kx) as isize - left as isize;
                                if iy < 0 || ix < 0 || iy >= x.h as isize || ix >= x.w as isize {
                                    continue;
                                }
                                let v = x.data
                                    [(iy as usize * x.w + ix as usize) * x.c + g * cin_g + ci];
                                acc += (v * w[((o * cin_g + ci) * k + ky) * k + kx]) as f64;
                            }
                        }
                    }
                    out[(oy * wo + ox) * cout + o] = acc as f32;
                }
            }
        }
        out
    }

    fn node(k: usize, stride: usize, groups: usize, pads: Option<[i64; 4]>) -> pb::NodeProto {
        let ints = |name: &str, v: Vec<i64>| pb::AttributeProto {
            name: name.into(),
            ints: v,
            ..Default::default()
        };
        let mut attribute = vec![
            ints("kernel_shape", vec![k as i64, k as i64]),
            ints("strides", vec![stride as i64, stride as i64]),
            pb::AttributeProto {
                name: "group".into(),
                i: groups as i64,
                ..Default::default()
            },
        ];
        match pads {
            Some(p) => attribute.push(ints("pads", p.to_vec())),
            None => attribute.push(pb::AttributeProto {
                name: "auto_pad".into(),
                s: b"SAME_UPPER".to_vec(),
                ..Default::default()
            }),
        }
        pb::NodeProto {
            input: vec!["x".into(), "w".into(), "b".into()],
            output: vec!["y".into()],
            op_type: "Conv".into(),
            attribute,
            ..Default::default()
        }
    }

    fn tensor(name: &str, dims: &[usize], data: &[f32]) -> pb::TensorProto {
        pb::TensorProto {
            name: name.into(),
            dims: dims.iter().map(|&d| d as i64).collect(),
            data_type: pb::tensor_proto::DataType::Float as i32,
            float_data: data.to_vec(),
            ..Default::default()
        }
    }

    /// Both kernel sets: the AVX2 ones (where the CPU has them) and the portable ones.
    fn both_paths(test: impl Fn()) {
        static SERIAL: Mutex<()> = Mutex::new(());
        let _guard = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
        for portable in [false, true] {
            PORTABLE_ONLY.store(portable, std::sync::atomic::Ordering::Relaxed);
            test();
        }
        PORTABLE_ONLY.store(false, std::sync::atomic::Ordering::Relaxed);
    }

    #[test]
    fn convolutions_match_the_direct_sum() {
        both_paths(convolutions_match_the_direct_sum_once);
    }

    #[test]
    fn blocks_match_their_layers() {
        both_paths(blocks_match_their_layers_once);
    }

    /// Every kernel path (group-1 with and without im2col, depthwise per-pixel and 4-pixel
    /// blocks, 32/16/8/1-wide channel blocks) against the direct sum, at odd sizes, with TF-SAME
    /// and explicit asymmetric padding, strides 1 and 2, with and without the ReLU6 clamp.
    fn convolutions_match_the_direct_sum_once() {
        let mut seed = 0;
        for &(h, w) in &[(7usize, 9usize), (12, 17), (5, 4)] {
            for &k in &[1usize, 3, 5] {
                for &stride in &[1usize, 2] {
                    for &pads in &[None, Some([1i64, 0, 2, 1])] {
                        for &(cin, cout, groups) in &[
                            (3usize, 8usize, 1usize),
                            (16, 24, 1),
                            (48, 48, 48),
                            (56, 56, 56),
                            (5, 5, 5),
                        ] {
                            seed += 1;
                            let x = random(h, w, cin, seed);
                            let wt = random(1, 1, cout * (cin / groups) * k * k, seed + 1000).data;
                            let b = random(1, 1, cout, seed + 2000).data;
                            let (tw, tb) = (
                                tensor("w", &[cout, cin / groups, k, k], &wt),
                                tensor("b", &[cout], &b),
                            );
                            let inits = HashMap::from([("w", &tw), ("b", &tb)]);
                            let Op::Conv(cv) =
                                conv(&node(k, stride, groups, pads), &inits).unwrap()
                            else {
                                panic!("Conv node parsed as another op");
                            };
                            let Ok((ho, wo, (top, left))) = cv.geometry(h, w) else {
                                continue;
                            };
                            let want =
                                naive(&x, &wt, &b, cout, groups, k, stride, (ho, wo, top, left));
                            for clamp in [None, Some(Clamp { lo: 0.0, hi: 0.5 })] {
                                let mut out = Hwc {
                                    h: ho,
                                    w: wo,
                                    c: cout,
                                    data: vec![f32::NAN; ho * wo * cout],
                                };
                                cv.apply(&x, &mut out, (top, left), clamp);
                                let case = format!(
                                    "{h}x{w} k{k} s{stride} pads {pads:?} {cin}->{cout}/{groups} clamp {clamp:?}"
                                );
                                for (i, (&got, &v)) in out.data.iter().zip(&want).enumerate() {
                                    let v = clamp.map_or(v, |c| v.clamp(c.lo, c.hi));
                                    assert!(
                                        (got - v).abs() <= 1e-4 * (1.0 + v.abs()),
                                        "{case}: value {i} is {got}, direct sum {v}"
                                    );
                                }
                            }
                        }
                    }
                }
            }
        }
    }

    fn stage(k: usize, stride: usize, cin: usize, cout: usize, seed: u64) -> Stage {
        let groups = if k == 1 { 1 } else { cin };
        let wt = random(1, 1, cout * (cin / groups) * k * k, seed).data;
        let b = random(1, 1, cout, seed + 1).data;
        let (tw, tb) = (
            tensor("w", &[cout, cin / groups, k, k], &wt),
            tensor("b", &[cout], &b),
        );
        let inits = HashMap::from([("w", &tw), ("b", &tb)]);
        let Ok(Op::Conv(conv)) = conv(&node(k, stride, groups, None), &inits) else {
            panic!("conv node did not parse");
        };
        Stage {
            conv,
            clamp: Some(Clamp { lo: 0.0, hi: 6.0 }),
        }
    }

    /// A fused block row by row equals its layers run one at a time (each checked against the
    /// direct sum above), across chunk boundaries (3 threads: the ring restarts per chunk), with
    /// and without the expand conv and the residual, strides 1 and 2, kernels 3 and 5.
    fn blocks_match_their_layers_once() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .unwrap();
        let mut seed = 50_000;
        for &(h, w) in &[(7usize, 9usize), (30, 21), (41, 16)] {
            for &k in &[3usize, 5] {
                for &stride in &[1usize, 2] {
                    for expand in [false, true] {
                        seed += 10;
                        let (cin, ce, cout) = if expand { (16, 48, 16) } else { (32, 32, 24) };
                        let residual = stride == 1 && cin == cout;
                        let mut project = stage(1, 1, ce, cout, seed + 2);
                        project.clamp = None;
                        let b = Block {
                            expand: expand.then(|| stage(1, 1, cin, ce, seed)),
                            dw: stage(k, stride, ce, ce, seed + 1),
                            project,
                            residual,
                        };
                        let x = random(h, w, cin, seed + 3);
                        // Layer by layer.
                        let run = |st: &Stage, x: &Hwc| {
                            let (ho, wo, origin) = st.conv.geometry(x.h, x.w).unwrap();
                            let mut o = Hwc {
                                h: ho,
                                w: wo,
                                c: st.conv.cout,
                                data: vec![f32::NAN; ho * wo * st.conv.cout],
                            };
                            st.conv.apply(x, &mut o, origin, st.clamp);
                            o
                        };
                        let e = b.expand.as_ref().map(|st| run(st, &x));
                        let mut want = run(&b.project, &run(&b.dw, e.as_ref().unwrap_or(&x)));
                        if residual {
                            for (v, r) in want.data.iter_mut().zip(&x.data) {
                                *v += r;
                            }
                        }
                        let (ho, wo, origin) = b.geometry(h, w).unwrap();
                        let mut got = Hwc {
                            h: ho,
                            w: wo,
                            c: cout,
                            data: vec![f32::NAN; ho * wo * cout],
                        };
                        pool.install(|| b.apply(&x, &mut got, origin));
                        for (i, (&g, &v)) in got.data.iter().zip(&want.data).enumerate() {
                            assert!(
                                (g - v).abs() <= 1e-4 * (1.0 + v.abs()),
                                "{h}x{w} k{k} s{stride} expand {expand}: value {i} is {g}, \
                                 layer by layer {v}"
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn unsupported_graphs_are_refused_by_name() {
        let inits = HashMap::new();
        let err = conv(&node(3, 1, 1, None), &inits).unwrap_err();
        assert!(format!("{err:#}").contains("weight `w`"), "{err:#}");
        let wt = vec![0.0; 4 * 2 * 9];
        let t = tensor("w", &[4, 2, 3, 3], &wt);
        let tb = tensor("b", &[4], &[0.0; 4]);
        let inits = HashMap::from([("w", &t), ("b", &tb)]);
        let err = conv(&node(3, 1, 2, None), &inits).unwrap_err();
        assert!(format!("{err:#}").contains("2 groups"), "{err:#}");
        let err = NativeC4::from_onnx(b"\x01\x02garbage").err().unwrap();
        assert!(format!("{err:#}").contains("ONNX"), "{err:#}");
    }
}
