//! The detector's geometric kernels against torchvision (fixtures written by
//! `scripts/detector_fixtures.py`; no Python needed here), plus a finite-difference check of the
//! RoIAlign backward through candle's autograd.

use candle_core::{Device, Tensor, Var};
use serde::Deserialize;
use showtell::detector::anchors::AnchorSpec;
use showtell::detector::boxes::{BoxCoder, batched_nms, nms};
use showtell::detector::roi_align::{self, Nhwc, Roi, RoiAlignParams};
use showtell::primitives::BBox;

fn fixture<T: serde::de::DeserializeOwned>(name: &str) -> T {
    let p = format!(
        "{}/tests/fixtures/detector/{name}",
        env!("CARGO_MANIFEST_DIR")
    );
    let s = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{p}: {e}"));
    serde_json::from_str(&s).unwrap_or_else(|e| panic!("{p}: {e}"))
}

#[derive(Deserialize)]
struct Fixture<C> {
    cases: Vec<C>,
}

#[derive(Deserialize)]
struct RoiCase {
    batch: usize,
    channels: usize,
    height: usize,
    width: usize,
    spatial_scale: f32,
    output_size: [usize; 2],
    sampling_ratio: i32,
    aligned: bool,
    input_nchw: Vec<f32>,
    rois: Vec<[f32; 5]>,
    output_rchw: Vec<f32>,
    grad_output_rchw: Vec<f32>,
    grad_input_nchw: Vec<f32>,
}

/// NCHW → NHWC.
fn to_nhwc(v: &[f32], n: usize, c: usize, h: usize, w: usize) -> Vec<f32> {
    let mut out = vec![0f32; v.len()];
    for b in 0..n {
        for ch in 0..c {
            for y in 0..h {
                for x in 0..w {
                    out[((b * h + y) * w + x) * c + ch] = v[((b * c + ch) * h + y) * w + x];
                }
            }
        }
    }
    out
}

fn rois_of(c: &RoiCase) -> Vec<Roi> {
    c.rois
        .iter()
        .map(|r| Roi {
            batch: r[0] as usize,
            x0: r[1],
            y0: r[2],
            x1: r[3],
            y1: r[4],
        })
        .collect()
}

fn params_of(c: &RoiCase) -> RoiAlignParams {
    RoiAlignParams {
        out_h: c.output_size[0],
        out_w: c.output_size[1],
        spatial_scale: c.spatial_scale,
        sampling_ratio: c.sampling_ratio,
        aligned: c.aligned,
    }
}

fn assert_close(got: &[f32], want: &[f32], tol: f32, what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let mut worst = (0usize, 0f32);
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        let e = (g - w).abs() / (1.0 + w.abs());
        if e > worst.1 {
            worst = (i, e);
        }
    }
    assert!(
        worst.1 <= tol,
        "{what}: element {} is {} but torchvision gives {} (rel. error {})",
        worst.0,
        got[worst.0],
        want[worst.0],
        worst.1
    );
}

#[test]
fn roi_align_matches_torchvision_forward_and_backward() {
    let f: Fixture<RoiCase> = fixture("roi_align.json");
    assert!(f.cases.len() >= 5);
    for (k, c) in f.cases.iter().enumerate() {
        let dims = Nhwc {
            n: c.batch,
            h: c.height,
            w: c.width,
            c: c.channels,
        };
        let (oh, ow) = (c.output_size[0], c.output_size[1]);
        let rois = rois_of(c);
        let p = params_of(c);
        let x = to_nhwc(&c.input_nchw, c.batch, c.channels, c.height, c.width);
        let y = roi_align::forward(&x, dims, &rois, &p);
        let want = to_nhwc(&c.output_rchw, rois.len(), c.channels, oh, ow);
        assert_close(&y, &want, 1e-5, &format!("case {k} forward"));
        assert!(
            want.iter().any(|v| v.abs() > 1e-3),
            "case {k}: fixture is all zeros"
        );

        let go = to_nhwc(&c.grad_output_rchw, rois.len(), c.channels, oh, ow);
        let gi = roi_align::backward(&go, dims, &rois, &p);
        let want = to_nhwc(&c.grad_input_nchw, c.batch, c.channels, c.height, c.width);
        assert_close(&gi, &want, 1e-5, &format!("case {k} backward"));

        // The same through the candle op and autograd.
        let var = Var::from_vec(
            x.clone(),
            (c.batch, c.height, c.width, c.channels),
            &Device::Cpu,
        )
        .unwrap();
        let out = roi_align::roi_align(var.as_tensor(), &rois, p).unwrap();
        assert_eq!(out.dims(), &[rois.len(), oh, ow, c.channels]);
        let go_t = Tensor::from_vec(go.clone(), out.shape(), &Device::Cpu).unwrap();
        let loss = (out * go_t).unwrap().sum_all().unwrap();
        let grads = loss.backward().unwrap();
        let g = grads.get(var.as_tensor()).unwrap();
        let g = g.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert_close(&g, &want, 1e-5, &format!("case {k} autograd"));
    }
}

#[test]
fn roi_align_backward_matches_finite_differences() {
    // A loss that weights every output differently, so each tap's gradient is visible.
    let (n, h, w, c) = (2usize, 9usize, 11usize, 3usize);
    let x: Vec<f32> = (0..n * h * w * c)
        .map(|i| ((i * 7919) % 101) as f32 / 50.0 - 1.0)
        .collect();
    let rois = vec![
        Roi {
            batch: 0,
            x0: 3.3,
            y0: 2.1,
            x1: 30.7,
            y1: 25.4,
        },
        Roi {
            batch: 1,
            x0: -4.0,
            y0: 10.0,
            x1: 12.0,
            y1: 40.0,
        },
        Roi {
            batch: 1,
            x0: 20.0,
            y0: 1.0,
            x1: 44.0,
            y1: 35.0,
        },
    ];
    let p = RoiAlignParams {
        out_h: 3,
        out_w: 2,
        spatial_scale: 0.25,
        sampling_ratio: 2,
        aligned: true,
    };
    let dims = Nhwc { n, h, w, c };
    let out_len = rois.len() * p.out_h * p.out_w * c;
    let weights: Vec<f64> = (0..out_len)
        .map(|i| ((i * 31) % 17) as f64 / 8.0 - 1.0)
        .collect();
    let loss = |x: &[f32]| -> f64 {
        roi_align::forward(x, dims, &rois, &p)
            .iter()
            .zip(&weights)
            .map(|(&y, &wt)| y as f64 * wt)
            .sum()
    };
    let go: Vec<f32> = weights.iter().map(|&v| v as f32).collect();
    let analytic = roi_align::backward(&go, dims, &rois, &p);
    // RoIAlign is piecewise linear in the features, so central differences are exact up to
    // rounding for any step; 1e-2 keeps f32 rounding small relative to the difference.
    let eps = 1e-2f32;
    let mut checked_nonzero = 0;
    for i in 0..x.len() {
        let mut xp = x.clone();
        xp[i] += eps;
        let mut xm = x.clone();
        xm[i] -= eps;
        let numeric = (loss(&xp) - loss(&xm)) / (2.0 * eps as f64);
        assert!(
            (numeric - analytic[i] as f64).abs() < 2e-3,
            "feature {i}: numeric {numeric}, analytic {}",
            analytic[i]
        );
        if analytic[i].abs() > 1e-3 {
            checked_nonzero += 1;
        }
    }
    assert!(
        checked_nonzero > 50,
        "only {checked_nonzero} non-zero gradients checked"
    );
}

#[derive(Deserialize)]
struct NmsCase {
    boxes: Vec<[f32; 4]>,
    scores: Vec<f32>,
    classes: Vec<usize>,
    iou_threshold: f32,
    keep: Vec<usize>,
}

fn bboxes(v: &[[f32; 4]]) -> Vec<BBox> {
    v.iter()
        .map(|b| BBox::new(b[0], b[1], b[2], b[3]))
        .collect()
}

#[test]
fn nms_matches_torchvision() {
    let f: Fixture<NmsCase> = fixture("nms.json");
    for (k, c) in f.cases.iter().enumerate() {
        let boxes = bboxes(&c.boxes);
        let multi = c.classes.iter().any(|&x| x != 0);
        let keep = if multi {
            batched_nms(&boxes, &c.scores, &c.classes, c.iou_threshold)
        } else {
            nms(&boxes, &c.scores, c.iou_threshold)
        };
        assert_eq!(keep, c.keep, "case {k}");
        assert!(keep.len() < boxes.len(), "case {k}: nothing suppressed");
    }
}

#[derive(Deserialize)]
struct CoderCase {
    weights: [f32; 4],
    anchors: Vec<[f32; 4]>,
    gt: Vec<[f32; 4]>,
    encoded: Vec<[f32; 4]>,
    deltas: Vec<[f32; 4]>,
    decoded: Vec<[f32; 4]>,
}

#[test]
fn box_coder_matches_torchvision_and_round_trips() {
    let f: Fixture<CoderCase> = fixture("box_coder.json");
    for c in &f.cases {
        let coder = BoxCoder { weights: c.weights };
        let anchors = bboxes(&c.anchors);
        let gts = bboxes(&c.gt);
        for i in 0..anchors.len() {
            let e = coder.encode(&gts[i], &anchors[i]);
            assert_close(
                &e,
                &c.encoded[i],
                1e-5,
                &format!("encode {i} {:?}", c.weights),
            );
            let d = coder.decode(&c.deltas[i], &anchors[i]);
            assert_close(
                &[d.x0, d.y0, d.x1, d.y1],
                &c.decoded[i],
                1e-5,
                &format!("decode {i} {:?}", c.weights),
            );
            let back = coder.decode(&e, &anchors[i]);
            assert_close(
                &[back.x0, back.y0, back.x1, back.y1],
                &c.gt[i],
                1e-5,
                &format!("round trip {i}"),
            );
        }
    }
}

#[derive(Deserialize)]
struct AnchorCase {
    sizes: Vec<f32>,
    aspect_ratios: Vec<f32>,
    image_size: [usize; 2],
    feature_size: [usize; 2],
    anchors: Vec<[f32; 4]>,
}

#[test]
fn anchors_match_torchvision() {
    let f: Fixture<AnchorCase> = fixture("anchors.json");
    for c in &f.cases {
        let spec = AnchorSpec {
            sizes: c.sizes.clone(),
            aspect_ratios: c.aspect_ratios.clone(),
        };
        let grid = spec.grid(
            c.image_size[0],
            c.image_size[1],
            c.feature_size[0],
            c.feature_size[1],
        );
        let got: Vec<[f32; 4]> = grid.iter().map(|b| [b.x0, b.y0, b.x1, b.y1]).collect();
        assert_eq!(got, c.anchors);
    }
}
