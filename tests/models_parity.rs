//! tract vs reference runtimes, fed by `scripts/model_parity.py` (ignored unless run by it:
//! it needs Python's TFLite interpreter and onnxruntime to write the references).

use std::path::{Path, PathBuf};

use serde::Deserialize;
use showtell::models::{ModelId, ensure, runtime};
use tract_onnx::prelude::Tensor;

#[derive(Deserialize)]
struct Blob {
    file: String,
    shape: Vec<usize>,
}

#[derive(Deserialize)]
struct Case {
    case: String,
    inputs: Vec<Blob>,
    refs: std::collections::BTreeMap<String, Vec<Blob>>,
    outputs: Option<Vec<String>>,
}

fn read_f32(dir: &Path, b: &Blob) -> Vec<f32> {
    let bytes = std::fs::read(dir.join(&b.file)).unwrap();
    let v: Vec<f32> = bytes
        .chunks(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    assert_eq!(
        v.len(),
        b.shape.iter().product::<usize>().max(1),
        "{}",
        b.file
    );
    v
}

#[test]
#[ignore = "run by scripts/model_parity.py"]
fn tract_matches_reference_runtimes() {
    let dir = PathBuf::from(std::env::var("SHOWTELL_PARITY_DIR").expect("SHOWTELL_PARITY_DIR"));
    let paths = ensure(&ModelId::ALL).unwrap();
    let mut cases: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "json"))
        .collect();
    cases.sort();
    println!(
        "\n{:<20} {:<20} {:>6} {:>12} {:>12}",
        "model", "reference", "output", "max |diff|", "max |ref|"
    );
    for c in cases {
        let case: Case = serde_json::from_slice(&std::fs::read(&c).unwrap()).unwrap();
        let id = ModelId::parse(&case.case).unwrap();
        let shapes: Vec<&[usize]> = case.inputs.iter().map(|b| b.shape.as_slice()).collect();
        let outs: Option<Vec<&str>> = case
            .outputs
            .as_ref()
            .map(|o| o.iter().map(|s| s.as_str()).collect());
        let plan = runtime::load_onnx(&paths.onnx(id).unwrap(), &shapes, outs.as_deref()).unwrap();
        let mut inputs: Vec<Tensor> = case
            .inputs
            .iter()
            .map(|b| Tensor::from_shape(&b.shape, &read_f32(&dir, b)).unwrap())
            .collect();
        inputs.truncate(plan.model().inputs.len());
        let got = runtime::run(&plan, inputs).unwrap();
        for (ref_name, refs) in &case.refs {
            for (j, r) in refs.iter().enumerate() {
                let want = read_f32(&dir, r);
                let have = runtime::floats(&got[j]).unwrap();
                assert_eq!(have.len(), want.len(), "{} output {j}", case.case);
                let diff = have
                    .iter()
                    .zip(&want)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0f32, f32::max);
                let scale = want.iter().map(|v| v.abs()).fold(0f32, f32::max);
                println!(
                    "{:<20} {:<20} {:>6} {:>12.3e} {:>12.3e}",
                    case.case, ref_name, j, diff, scale
                );
                assert!(
                    diff <= 1e-3 * scale.max(1.0),
                    "{} vs {ref_name} output {j}: {diff}",
                    case.case
                );
            }
        }
    }
}
