//! `x · W` for a constant `x` (frozen backbone features) and a trained `W`.
//!
//! Candle's matmul backward always computes both operand gradients; for the neck's 1×1
//! convolutions over frozen features the gradient with respect to the features is half the
//! backward cost and is never used. This op carries `x` as a constant and only returns `∂W`.

use candle_core::{CpuStorage, CustomOp1, Device, Layout, Shape, Tensor};

struct ConstLhsMatmul {
    x: Tensor,
}

impl CustomOp1 for ConstLhsMatmul {
    fn name(&self) -> &'static str {
        "const-lhs-matmul"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let CpuStorage::F32(data) = s else {
            candle_core::bail!("const_lhs_matmul supports f32 only");
        };
        let Some((o0, o1)) = l.contiguous_offsets() else {
            candle_core::bail!("const_lhs_matmul needs a contiguous weight");
        };
        let w = Tensor::from_slice(&data[o0..o1], l.shape(), &Device::Cpu)?;
        let y = self.x.matmul(&w)?;
        let shape = y.shape().clone();
        Ok((CpuStorage::F32(y.flatten_all()?.to_vec1::<f32>()?), shape))
    }

    fn bwd(
        &self,
        _w: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        Ok(Some(self.x.t()?.matmul(&grad.detach())?))
    }
}

/// `x · w` (`[M, K] · [K, N]`), differentiable in `w` only; `x` is treated as a constant.
pub fn const_lhs_matmul(x: &Tensor, w: &Tensor) -> candle_core::Result<Tensor> {
    let (m, k) = x.dims2()?;
    let (k2, _) = w.dims2()?;
    if k != k2 {
        candle_core::bail!("const_lhs_matmul: [{m}, {k}] · [{k2}, _] do not chain");
    }
    w.contiguous()?.apply_op1(ConstLhsMatmul { x: x.detach() })
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Var;

    #[test]
    fn forward_and_weight_gradient_match_plain_matmul() {
        let dev = Device::Cpu;
        let x = Tensor::from_vec(
            (0..12).map(|i| i as f32 * 0.3 - 1.0).collect(),
            (4, 3),
            &dev,
        )
        .unwrap();
        let w0: Vec<f32> = (0..6).map(|i| (i as f32 - 2.5) * 0.7).collect();
        let g =
            Tensor::from_vec((0..8).map(|i| (i % 3) as f32 - 1.0).collect(), (4, 2), &dev).unwrap();
        let grad_of = |custom: bool| {
            let w = Var::from_vec(w0.clone(), (3, 2), &dev).unwrap();
            let y = if custom {
                const_lhs_matmul(&x, w.as_tensor()).unwrap()
            } else {
                x.matmul(w.as_tensor()).unwrap()
            };
            let loss = (&y * &g).unwrap().sum_all().unwrap();
            let grads = loss.backward().unwrap();
            (
                y.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
                grads
                    .get(w.as_tensor())
                    .unwrap()
                    .flatten_all()
                    .unwrap()
                    .to_vec1::<f32>()
                    .unwrap(),
            )
        };
        assert_eq!(grad_of(true), grad_of(false));
    }
}
