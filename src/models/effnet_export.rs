//! EfficientNet-Lite0 state dict → ONNX, in Rust (no torch, no Python).
//!
//! Lite0 is the EfficientNet-B0 block layout with ReLU6, no squeeze-excite, fixed 32-channel stem
//! and 1280-channel head. Each BatchNorm (eps 1e-3) is folded into the convolution before it, so
//! the graph has only Conv, Clip, Add, GlobalAveragePool, Flatten and Gemm. TF "SAME" padding is
//! ONNX `auto_pad = SAME_UPPER` (the extra row/column goes bottom/right), which stays correct for
//! any input size.

use std::collections::BTreeMap;

use anyhow::{Context, Result, ensure};
use prost::Message;
use tract_onnx::pb;

use super::torch_pickle::FloatTensor;

const BN_EPS: f32 = 1e-3;
/// Stage layout of EfficientNet-B0/Lite0: (repeats, first stride, output channels).
const STAGES: [(usize, usize, usize); 7] = [
    (1, 1, 16),
    (2, 2, 24),
    (2, 2, 40),
    (3, 2, 80),
    (3, 1, 112),
    (4, 2, 192),
    (1, 1, 320),
];
/// Blocks whose outputs are the stride-8 and stride-16 feature maps.
const C3_BLOCK: usize = 4;
const C4_BLOCK: usize = 10;

/// Build the ONNX model bytes from the state dict.
pub fn export(sd: &BTreeMap<String, FloatTensor>) -> Result<Vec<u8>> {
    let mut g = Graph::default();
    let mut x = "image".to_string();
    x = g.conv_bn(sd, &x, "_conv_stem", "_bn0", 2, 1, true)?;
    let mut block = 0;
    for &(repeats, stride, out_ch) in &STAGES {
        for r in 0..repeats {
            let s = if r == 0 { stride } else { 1 };
            let p = format!("_blocks.{block}");
            let input = x.clone();
            let in_ch = channels_in(sd, &p)?;
            let mut y = input.clone();
            if sd.contains_key(&format!("{p}._expand_conv.weight")) {
                y = g.conv_bn(
                    sd,
                    &y,
                    &format!("{p}._expand_conv"),
                    &format!("{p}._bn0"),
                    1,
                    1,
                    true,
                )?;
            }
            let dw = get(sd, &format!("{p}._depthwise_conv.weight"))?;
            let groups = dw.shape[0];
            y = g.conv_bn(
                sd,
                &y,
                &format!("{p}._depthwise_conv"),
                &format!("{p}._bn1"),
                s,
                groups,
                true,
            )?;
            y = g.conv_bn(
                sd,
                &y,
                &format!("{p}._project_conv"),
                &format!("{p}._bn2"),
                1,
                1,
                false,
            )?;
            let proj = get(sd, &format!("{p}._project_conv.weight"))?;
            ensure!(
                proj.shape[0] == out_ch,
                "{p}: {} output channels, expected {out_ch}",
                proj.shape[0]
            );
            if s == 1 && in_ch == out_ch {
                y = g.node("Add", &[&input, &y], vec![]);
            }
            x = match block {
                C3_BLOCK => g.rename(&y, "c3"),
                C4_BLOCK => g.rename(&y, "c4"),
                _ => y,
            };
            block += 1;
        }
    }
    ensure!(
        !sd.contains_key(&format!("_blocks.{block}._project_conv.weight")),
        "state dict has more than {block} blocks: not EfficientNet-Lite0"
    );
    let c5 = g.conv_bn(sd, &x, "_conv_head", "_bn1", 1, 1, true)?;
    let c5 = g.rename(&c5, "c5");
    let pooled = g.node("GlobalAveragePool", &[&c5], vec![]);
    let flat = g.node("Flatten", &[&pooled], vec![int_attr("axis", 1)]);
    let fc_w = g.init_tensor("fc.weight", get(sd, "_fc.weight")?);
    let fc_b = g.init_tensor("fc.bias", get(sd, "_fc.bias")?);
    let logits = g.node("Gemm", &[&flat, &fc_w, &fc_b], vec![int_attr("transB", 1)]);
    g.rename(&logits, "logits");
    Ok(g.into_model().encode_to_vec())
}

fn channels_in(sd: &BTreeMap<String, FloatTensor>, p: &str) -> Result<usize> {
    let key = if sd.contains_key(&format!("{p}._expand_conv.weight")) {
        format!("{p}._expand_conv.weight")
    } else {
        format!("{p}._depthwise_conv.weight")
    };
    Ok(get(sd, &key)?.shape[if key.contains("expand") { 1 } else { 0 }])
}

fn get<'a>(sd: &'a BTreeMap<String, FloatTensor>, k: &str) -> Result<&'a FloatTensor> {
    sd.get(k)
        .with_context(|| format!("state dict has no `{k}`: not EfficientNet-Lite0 weights"))
}

fn int_attr(name: &str, v: i64) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.into(),
        r#type: pb::attribute_proto::AttributeType::Int as i32,
        i: v,
        ..Default::default()
    }
}

fn ints_attr(name: &str, v: &[i64]) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.into(),
        r#type: pb::attribute_proto::AttributeType::Ints as i32,
        ints: v.to_vec(),
        ..Default::default()
    }
}

fn str_attr(name: &str, v: &str) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.into(),
        r#type: pb::attribute_proto::AttributeType::String as i32,
        s: v.as_bytes().to_vec(),
        ..Default::default()
    }
}

#[derive(Default)]
struct Graph {
    nodes: Vec<pb::NodeProto>,
    inits: Vec<pb::TensorProto>,
    n: usize,
    outputs: Vec<String>,
}

impl Graph {
    fn node(&mut self, op: &str, inputs: &[&str], attrs: Vec<pb::AttributeProto>) -> String {
        self.n += 1;
        let out = format!("t{}", self.n);
        self.nodes.push(pb::NodeProto {
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: vec![out.clone()],
            name: format!("{op}_{}", self.n),
            op_type: op.into(),
            attribute: attrs,
            ..Default::default()
        });
        out
    }

    /// Give the last node's output a public name and make it a graph output.
    fn rename(&mut self, tensor: &str, name: &str) -> String {
        for n in &mut self.nodes {
            for o in &mut n.output {
                if o == tensor {
                    *o = name.to_string();
                }
            }
            for i in &mut n.input {
                if i == tensor {
                    *i = name.to_string();
                }
            }
        }
        self.outputs.push(name.to_string());
        name.to_string()
    }

    fn init(&mut self, name: &str, shape: &[usize], data: &[f32]) -> String {
        self.inits.push(pb::TensorProto {
            dims: shape.iter().map(|&d| d as i64).collect(),
            data_type: pb::tensor_proto::DataType::Float as i32,
            name: name.into(),
            raw_data: data.iter().flat_map(|v| v.to_le_bytes()).collect(),
            ..Default::default()
        });
        name.to_string()
    }

    fn init_tensor(&mut self, name: &str, t: &FloatTensor) -> String {
        self.init(name, &t.shape, &t.data)
    }

    /// Conv (BN folded in) with TF-SAME padding, optionally followed by ReLU6.
    #[allow(clippy::too_many_arguments)]
    fn conv_bn(
        &mut self,
        sd: &BTreeMap<String, FloatTensor>,
        x: &str,
        conv: &str,
        bn: &str,
        stride: usize,
        groups: usize,
        relu6: bool,
    ) -> Result<String> {
        let w = get(sd, &format!("{conv}.weight"))?;
        ensure!(w.shape.len() == 4, "{conv}.weight: rank {}", w.shape.len());
        let gamma = get(sd, &format!("{bn}.weight"))?;
        let beta = get(sd, &format!("{bn}.bias"))?;
        let mean = get(sd, &format!("{bn}.running_mean"))?;
        let var = get(sd, &format!("{bn}.running_var"))?;
        let oc = w.shape[0];
        for (t, what) in [
            (gamma, "weight"),
            (beta, "bias"),
            (mean, "mean"),
            (var, "var"),
        ] {
            ensure!(
                t.data.len() == oc,
                "{bn}.{what}: {} values for {oc} channels",
                t.data.len()
            );
        }
        let per_oc = w.data.len() / oc;
        let mut wf = w.data.clone();
        let mut bf = vec![0f32; oc];
        for o in 0..oc {
            let s = gamma.data[o] / (var.data[o] + BN_EPS).sqrt();
            wf[o * per_oc..(o + 1) * per_oc]
                .iter_mut()
                .for_each(|v| *v *= s);
            bf[o] = beta.data[o] - mean.data[o] * s;
        }
        let wn = self.init(&format!("{conv}.w"), &w.shape, &wf);
        let bn_ = self.init(&format!("{conv}.b"), &[oc], &bf);
        let k = w.shape[2] as i64;
        let attrs = vec![
            ints_attr("kernel_shape", &[k, w.shape[3] as i64]),
            ints_attr("strides", &[stride as i64, stride as i64]),
            int_attr("group", groups as i64),
            str_attr("auto_pad", "SAME_UPPER"),
        ];
        let y = self.node("Conv", &[x, &wn, &bn_], attrs);
        if !relu6 {
            return Ok(y);
        }
        if !self.inits.iter().any(|t| t.name == "zero") {
            self.init("zero", &[], &[0.0]);
            self.init("six", &[], &[6.0]);
        }
        Ok(self.node("Clip", &[&y, "zero", "six"], vec![]))
    }

    fn into_model(self) -> pb::ModelProto {
        // Outputs get no shape (`None`): an empty dim list would declare a scalar.
        let f32_ty = |dims: Option<Vec<pb::tensor_shape_proto::Dimension>>| pb::TypeProto {
            value: Some(pb::type_proto::Value::TensorType(pb::type_proto::Tensor {
                elem_type: pb::tensor_proto::DataType::Float as i32,
                shape: dims.map(|dim| pb::TensorShapeProto { dim }),
            })),
            ..Default::default()
        };
        use pb::tensor_shape_proto::{Dimension, dimension::Value as D};
        let dim = |v: D| Dimension {
            value: Some(v),
            ..Default::default()
        };
        let input = pb::ValueInfoProto {
            name: "image".into(),
            r#type: Some(f32_ty(Some(vec![
                dim(D::DimValue(1)),
                dim(D::DimValue(3)),
                dim(D::DimParam("height".into())),
                dim(D::DimParam("width".into())),
            ]))),
            ..Default::default()
        };
        let outputs = self
            .outputs
            .iter()
            .map(|n| pb::ValueInfoProto {
                name: n.clone(),
                r#type: Some(f32_ty(None)),
                ..Default::default()
            })
            .collect();
        pb::ModelProto {
            ir_version: 7,
            opset_import: vec![pb::OperatorSetIdProto {
                domain: String::new(),
                version: 13,
            }],
            producer_name: "showtell".into(),
            producer_version: env!("CARGO_PKG_VERSION").into(),
            doc_string: "EfficientNet-Lite0 (ImageNet-1k), BN folded; input RGB (x-127)/128".into(),
            graph: Some(pb::GraphProto {
                node: self.nodes,
                name: "efficientnet_lite0".into(),
                initializer: self.inits,
                input: vec![input],
                output: outputs,
                ..Default::default()
            }),
            ..Default::default()
        }
    }
}
