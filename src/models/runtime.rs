//! Loading ONNX into tract, input tensors from images, and the thread setting.

use std::path::Path;
use std::sync::Arc;

use anyhow::{Context, Result, anyhow};
use tract_onnx::prelude::*;

/// An optimised, runnable tract plan.
pub type Plan = Arc<TypedRunnableModel>;

/// Load `path`, fix the given inputs to concrete f32 shapes (by position), optionally cut the
/// graph at `outputs` (tensor names), optimise.
///
/// Fixing shapes before optimisation lets tract pick its fastest kernels and fold shape
/// arithmetic; callers keep one plan per input size.
pub fn load_onnx(path: &Path, inputs: &[&[usize]], outputs: Option<&[&str]>) -> Result<Plan> {
    let err = |e: anyhow::Error| anyhow!("{e:?}");
    let mut model = tract_onnx::onnx()
        .model_for_path(path)
        .map_err(err)
        .with_context(|| format!("loading ONNX {}", path.display()))?;
    for (i, shape) in inputs.iter().enumerate() {
        model = model
            .with_input_fact(i, f32::fact(*shape).into())
            .map_err(err)
            .with_context(|| format!("{}: setting input {i} to {shape:?}", path.display()))?;
    }
    if let Some(outs) = outputs {
        model = model
            .with_outputs_by_name(outs)
            .map_err(err)
            .with_context(|| format!("{}: cutting at outputs {outs:?}", path.display()))?;
    }
    let plan = model
        .into_optimized()
        .map_err(err)
        .and_then(|m| m.into_runnable().map_err(err))
        .with_context(|| format!("{}: optimising for inputs {inputs:?}", path.display()))?;
    Ok(plan)
}

/// Run a plan on f32 inputs, returning the outputs as owned f32 tensors.
pub fn run(plan: &Plan, inputs: Vec<Tensor>) -> Result<Vec<Tensor>> {
    let outs = plan
        .run(inputs.into_iter().map(|t| t.into_tvalue()).collect())
        .map_err(|e| anyhow!("{e:?}"))
        .context("running the model")?;
    Ok(outs.into_iter().map(|v| v.into_tensor()).collect())
}

/// Flat f32 view of an output.
pub fn floats(t: &Tensor) -> Result<&[f32]> {
    t.try_as_plain_ram()
        .and_then(|v| v.as_slice::<f32>())
        .map_err(|e| anyhow!("model output is not plain f32: {e:?}"))
}

/// Use `n` threads for tract's matrix products (1 = tract's default, single-threaded).
///
/// Process-wide: tract keeps one default executor.
pub fn set_threads(n: usize) {
    use tract_linalg::multithread::{Executor, set_default_executor};
    if n <= 1 {
        set_default_executor(Executor::SingleThread);
    } else {
        set_default_executor(Executor::multithread(n));
    }
}

/// Below this many matmul panels tract runs a product on one thread (tract's default 64);
/// 0 threads every product. Only matters with [`set_threads`] > 1.
pub fn set_threading_panel_threshold(panels: usize) {
    tract_linalg::multithread::set_threading_panel_threshold(panels);
}
