//! The `onnx` seeder on real ONNX files that follow (or break) the contract of `docs/seeds.md`,
//! built here with tract's protobuf types: a 1×1 convolution that scores "blue minus red" per
//! pixel is a (tiny) segmentation model; its maximum logit, squashed, is the mask's score.

use std::path::Path;

use image::{Rgb, RgbImage};
use prost::Message;
use showtell::primitives::{BBox, Mask, Side};
use showtell::sodc::seed::frames::SeedVideo;
use showtell::sodc::seed::onnx::OnnxSeeder;
use tract_onnx::pb;
use tract_onnx::pb::tensor_shape_proto::{Dimension, dimension::Value as D};

/// Frames 64×48, grey, with a blue square at (20..40, 10..30) from frame 1 on.
fn frames(dir: &Path, n: usize) {
    std::fs::create_dir_all(dir).unwrap();
    for i in 0..n {
        let mut img = RgbImage::from_pixel(64, 48, Rgb([150, 150, 150]));
        if i > 0 {
            for y in 10..30 {
                for x in 20..40 {
                    img.put_pixel(x, y, Rgb([20, 40, 220]));
                }
            }
        }
        img.save(dir.join(format!("{i:05}.png"))).unwrap();
    }
}

struct Spec {
    input_name: &'static str,
    /// `None`: symbolic height and width.
    input_hw: Option<(i64, i64)>,
    channels: i64,
    scores: bool,
    /// Extra scores (a shape mismatch with the masks).
    scores_extra: bool,
    hand: bool,
    hand_boxes: bool,
}

impl Default for Spec {
    fn default() -> Self {
        Self {
            input_name: "image",
            input_hw: Some((24, 32)),
            channels: 3,
            scores: true,
            scores_extra: false,
            hand: true,
            hand_boxes: true,
        }
    }
}

fn tensor(name: &str, dims: &[i64], data: &[f32]) -> pb::TensorProto {
    pb::TensorProto {
        dims: dims.to_vec(),
        data_type: pb::tensor_proto::DataType::Float as i32,
        name: name.into(),
        raw_data: data.iter().flat_map(|v| v.to_le_bytes()).collect(),
        ..Default::default()
    }
}

fn node(op: &str, inputs: &[&str], output: &str, attrs: Vec<pb::AttributeProto>) -> pb::NodeProto {
    pb::NodeProto {
        input: inputs.iter().map(|s| s.to_string()).collect(),
        output: vec![output.into()],
        name: output.into(),
        op_type: op.into(),
        attribute: attrs,
        ..Default::default()
    }
}

fn ints(name: &str, v: &[i64]) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.into(),
        r#type: pb::attribute_proto::AttributeType::Ints as i32,
        ints: v.to_vec(),
        ..Default::default()
    }
}

fn int(name: &str, v: i64) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.into(),
        r#type: pb::attribute_proto::AttributeType::Int as i32,
        i: v,
        ..Default::default()
    }
}

fn value(name: &str, dims: Option<Vec<Dimension>>) -> pb::ValueInfoProto {
    pb::ValueInfoProto {
        name: name.into(),
        r#type: Some(pb::TypeProto {
            value: Some(pb::type_proto::Value::TensorType(pb::type_proto::Tensor {
                elem_type: pb::tensor_proto::DataType::Float as i32,
                shape: dims.map(|dim| pb::TensorShapeProto { dim }),
            })),
            ..Default::default()
        }),
        ..Default::default()
    }
}

fn dim(v: D) -> Dimension {
    Dimension {
        value: Some(v),
        ..Default::default()
    }
}

/// Two masks: channel 0 = 8·(B − R) − 1 ("blue"), channel 1 = 8·(R − B) − 1 ("red"), as
/// `1×2×H×W` logits; scores = sigmoid(max logit) per mask, `1×2`; hand = [0.8, 0.2] (right,
/// left); hand_boxes one box `1×1×4`.
fn model(path: &Path, s: &Spec) {
    let c = s.channels as usize;
    let mut w = vec![0f32; 2 * c];
    if c == 3 {
        w[0] = -8.0;
        w[2] = 8.0;
        w[3] = 8.0;
        w[5] = -8.0;
    }
    let mut inits = vec![
        tensor("w", &[2, s.channels, 1, 1], &w),
        tensor("b", &[2], &[-1.0, -1.0]),
        tensor("hand_v", &[1, 2], &[0.8, 0.2]),
        tensor("hand_boxes_v", &[1, 1, 4], &[4.0, 2.0, 20.0, 14.0]),
        tensor("extra", &[1, 1], &[0.9]),
    ];
    let mut nodes = vec![
        node(
            "Conv",
            &[s.input_name, "w", "b"],
            "masks",
            vec![ints("kernel_shape", &[1, 1])],
        ),
        node(
            "ReduceMax",
            &["masks"],
            "max",
            vec![ints("axes", &[2, 3]), int("keepdims", 0)],
        ),
    ];
    let mut outputs = vec![value("masks", None)];
    if s.scores {
        if s.scores_extra {
            nodes.push(node("Sigmoid", &["max"], "sig", vec![]));
            nodes.push(node(
                "Concat",
                &["sig", "extra"],
                "scores",
                vec![int("axis", 1)],
            ));
        } else {
            nodes.push(node("Sigmoid", &["max"], "scores", vec![]));
        }
        outputs.push(value("scores", None));
    }
    if s.hand {
        nodes.push(node("Identity", &["hand_v"], "hand", vec![]));
        outputs.push(value("hand", None));
    }
    if s.hand_boxes {
        nodes.push(node("Identity", &["hand_boxes_v"], "hand_boxes", vec![]));
        outputs.push(value("hand_boxes", None));
    }
    let (h, w) = match s.input_hw {
        Some((h, w)) => (D::DimValue(h), D::DimValue(w)),
        None => (D::DimParam("height".into()), D::DimParam("width".into())),
    };
    let input = value(
        s.input_name,
        Some(vec![
            dim(D::DimValue(1)),
            dim(D::DimValue(s.channels)),
            dim(h),
            dim(w),
        ]),
    );
    inits.retain(|t| nodes.iter().any(|n| n.input.contains(&t.name)));
    let m = pb::ModelProto {
        ir_version: 7,
        opset_import: vec![pb::OperatorSetIdProto {
            domain: String::new(),
            version: 13,
        }],
        producer_name: "showtell tests".into(),
        graph: Some(pb::GraphProto {
            node: nodes,
            name: "blue_minus_red".into(),
            initializer: inits,
            input: vec![input],
            output: outputs,
            ..Default::default()
        }),
        ..Default::default()
    };
    std::fs::write(path, m.encode_to_vec()).unwrap();
}

#[test]
fn a_contract_model_seeds_the_blue_square() {
    let t = tempfile::tempdir().unwrap();
    frames(&t.path().join("v"), 3);
    let video = SeedVideo::open(&t.path().join("v"), None, None).unwrap();
    let square = Mask::from_box(64, 48, &BBox::new(20.0, 10.0, 40.0, 30.0));
    for (name, hw) in [("fixed", Some((24, 32))), ("symbolic", None)] {
        let p = t.path().join(format!("{name}.onnx"));
        model(
            &p,
            &Spec {
                input_hw: hw,
                ..Spec::default()
            },
        );
        let seeder = OnnxSeeder::load(&p, 64, 48, 0.5).unwrap();
        assert_eq!(
            seeder.input_size(),
            hw.map_or((64, 48), |(h, w)| (w as u32, h as u32))
        );
        let set = seeder.run(&video).unwrap();
        // Frame 0 has no square: blue logit max = −1 → score 0.27, dropped; the "red" mask never
        // scores. Frames 1, 2: one seed each, the square, held by the right hand.
        assert_eq!(set.seeds.len(), 2, "{name}: {:?}", set.seeds);
        for (s, f) in set.seeds.iter().zip([1, 2]) {
            assert_eq!(s.frame, f);
            assert_eq!(s.hand, Some(Side::Right));
            let want = 1.0 / (1.0 + (-(8.0 * 200.0 / 255.0 - 1.0f32)).exp());
            assert!(
                (s.score - want).abs() < 1e-3,
                "{name}: score {} vs {want}",
                s.score
            );
            let m = Mask::from_coco(s.mask.as_ref().unwrap()).unwrap();
            let iou = m.iou(&square).unwrap();
            // At half resolution the square's edge pixels blur into the mask (measured 22×22 px
            // for the 20×20 square, IoU 0.83); at the frame's own size it is exact.
            let bar = if hw.is_some() { 0.8 } else { 0.99 };
            assert!(
                iou > bar,
                "{name}: IoU {iou} with the square ({:?})",
                s.bbox
            );
        }
        // One hand box per frame, scaled from the model input to the frame.
        assert_eq!(set.hands.len(), 3);
        let want = match hw {
            Some(_) => BBox::new(8.0, 4.0, 40.0, 28.0),
            None => BBox::new(4.0, 2.0, 20.0, 14.0),
        };
        assert_eq!(set.hands[0].bbox, want, "{name}");
        assert!(set.producer.starts_with(&format!("onnx:{name}.onnx")));
        assert!(set.inputs.values().any(|v| v.len() == 64));
    }
}

fn load_error(s: Spec) -> String {
    let t = tempfile::tempdir().unwrap();
    let p = t.path().join("m.onnx");
    model(&p, &s);
    match OnnxSeeder::load(&p, 64, 48, 0.5) {
        Ok(_) => panic!("model loaded"),
        Err(e) => format!("{e:#}"),
    }
}

#[test]
fn contract_errors_say_what_was_expected() {
    let e = load_error(Spec {
        input_name: "pixels",
        ..Spec::default()
    });
    assert!(
        e.contains("the contract wants one input named `image`, the model has [\"pixels\"]"),
        "{e}"
    );
    let e = load_error(Spec {
        scores: false,
        ..Spec::default()
    });
    assert!(
        e.contains("the contract wants an output named `scores`; the model's outputs are"),
        "{e}"
    );
    let e = load_error(Spec {
        channels: 1,
        ..Spec::default()
    });
    assert!(
        e.contains("has 1 channels") && e.contains("the contract wants 3 (RGB)"),
        "{e}"
    );
    // Not ONNX at all: the error names the file.
    let t = tempfile::tempdir().unwrap();
    let p = t.path().join("junk.onnx");
    std::fs::write(&p, b"not a model").unwrap();
    let e = format!("{:#}", OnnxSeeder::load(&p, 64, 48, 0.5).err().unwrap());
    assert!(e.contains("junk.onnx"), "{e}");
}

#[test]
fn outputs_breaking_the_contract_fail_at_run_time_with_the_frame() {
    let t = tempfile::tempdir().unwrap();
    let p = t.path().join("m.onnx");
    model(
        &p,
        &Spec {
            scores_extra: true,
            ..Spec::default()
        },
    );
    let seeder = OnnxSeeder::load(&p, 64, 48, 0.5).unwrap();
    let img = RgbImage::new(64, 48);
    let e = format!("{:#}", seeder.run_frame(0, &img).unwrap_err());
    assert!(
        e.contains("output `scores` has shape [1, 3], the contract wants N = 2 scores"),
        "{e}"
    );
    let e = format!(
        "{:#}",
        seeder.run_frame(0, &RgbImage::new(32, 32)).unwrap_err()
    );
    assert!(
        e.contains("frame 0 is (32, 32), the seeder was planned for (64, 48)"),
        "{e}"
    );
}
