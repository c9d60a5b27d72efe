//! 3×3, stride-1, zero-padded im2col as a candle custom op with a hand-written col2im backward.
//!
//! Built from `pad` + nine `narrow`s + `cat`, the same thing costs ten full copies forward and,
//! backward, nine zero-filled full-size gradients summed together; this op reads and writes each
//! value once in either direction.

use candle_core::{CpuStorage, CustomOp1, Layout, Shape, Tensor};
use rayon::prelude::*;

/// `[H, W, C]` → `[H·W, 9·C]`; column block `k = 3·dy + dx` holds the pixel at
/// `(y + dy − 1, x + dx − 1)`, zero outside the map.
pub fn forward(x: &[f32], h: usize, w: usize, c: usize) -> Vec<f32> {
    let mut out = vec![0f32; h * w * 9 * c];
    if c == 0 {
        return out;
    }
    out.par_chunks_mut(w * 9 * c)
        .enumerate()
        .for_each(|(y, rows)| {
            for xx in 0..w {
                let row = &mut rows[xx * 9 * c..][..9 * c];
                for dy in 0..3 {
                    let sy = y as isize + dy as isize - 1;
                    if sy < 0 || sy >= h as isize {
                        continue;
                    }
                    for dx in 0..3 {
                        let sx = xx as isize + dx as isize - 1;
                        if sx < 0 || sx >= w as isize {
                            continue;
                        }
                        let src = &x[(sy as usize * w + sx as usize) * c..][..c];
                        row[(dy * 3 + dx) * c..][..c].copy_from_slice(src);
                    }
                }
            }
        });
    out
}

/// Adjoint of [`forward`]: each input pixel sums the gradient of the (up to) nine output
/// positions that copied it. Parallel over input rows, so no two threads write the same value.
pub fn backward(g: &[f32], h: usize, w: usize, c: usize) -> Vec<f32> {
    let mut out = vec![0f32; h * w * c];
    if c == 0 {
        return out;
    }
    out.par_chunks_mut(w * c)
        .enumerate()
        .for_each(|(sy, rows)| {
            for sx in 0..w {
                let acc = &mut rows[sx * c..][..c];
                for dy in 0..3 {
                    // Output row y read this pixel through offset dy when y + dy − 1 = sy.
                    let y = sy as isize + 1 - dy as isize;
                    if y < 0 || y >= h as isize {
                        continue;
                    }
                    for dx in 0..3 {
                        let x = sx as isize + 1 - dx as isize;
                        if x < 0 || x >= w as isize {
                            continue;
                        }
                        let src = &g[((y as usize * w + x as usize) * 9 + dy * 3 + dx) * c..][..c];
                        for (a, &v) in acc.iter_mut().zip(src) {
                            *a += v;
                        }
                    }
                }
            }
        });
    out
}

struct Im2Col3x3;

fn hwc(shape: &Shape) -> candle_core::Result<(usize, usize, usize)> {
    match shape.dims() {
        &[h, w, c] => Ok((h, w, c)),
        d => candle_core::bail!("im2col expects [H, W, C], got {d:?}"),
    }
}

impl CustomOp1 for Im2Col3x3 {
    fn name(&self) -> &'static str {
        "im2col-3x3"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let CpuStorage::F32(data) = s else {
            candle_core::bail!("im2col supports f32 only");
        };
        let Some((o0, o1)) = l.contiguous_offsets() else {
            candle_core::bail!("im2col needs a contiguous input");
        };
        let (h, w, c) = hwc(l.shape())?;
        let out = forward(&data[o0..o1], h, w, c);
        Ok((CpuStorage::F32(out), Shape::from((h * w, 9 * c))))
    }

    fn bwd(
        &self,
        arg: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        let (h, w, c) = hwc(arg.shape())?;
        let g = grad.flatten_all()?.to_vec1::<f32>()?;
        let gi = backward(&g, h, w, c);
        Ok(Some(Tensor::from_vec(gi, (h, w, c), arg.device())?))
    }
}

/// `[H, W, C]` → `[H·W, 9·C]` (see [`forward`]), differentiable.
pub fn im2col3x3(x: &Tensor) -> candle_core::Result<Tensor> {
    x.contiguous()?.apply_op1(Im2Col3x3)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_pad_narrow_cat_and_is_its_adjoint() {
        let (h, w, c) = (4, 5, 3);
        let x: Vec<f32> = (0..h * w * c).map(|i| i as f32 * 0.5 - 7.0).collect();
        let t = Tensor::from_vec(x.clone(), (h, w, c), &candle_core::Device::Cpu).unwrap();
        let padded = t
            .pad_with_zeros(0, 1, 1)
            .unwrap()
            .pad_with_zeros(1, 1, 1)
            .unwrap();
        let mut cols = Vec::new();
        for dy in 0..3 {
            for dx in 0..3 {
                cols.push(padded.narrow(0, dy, h).unwrap().narrow(1, dx, w).unwrap());
            }
        }
        let want = Tensor::cat(&cols, 2).unwrap().flatten_all().unwrap();
        assert_eq!(forward(&x, h, w, c), want.to_vec1::<f32>().unwrap());
        // <A x, g> = <x, Aᵀ g> for a random-ish g.
        let g: Vec<f32> = (0..h * w * 9 * c)
            .map(|i| ((i * 37) % 11) as f32 - 5.0)
            .collect();
        let ax = forward(&x, h, w, c);
        let atg = backward(&g, h, w, c);
        let lhs: f64 = ax
            .iter()
            .zip(&g)
            .map(|(a, b)| (*a as f64) * (*b as f64))
            .sum();
        let rhs: f64 = x
            .iter()
            .zip(&atg)
            .map(|(a, b)| (*a as f64) * (*b as f64))
            .sum();
        assert!(
            (lhs - rhs).abs() < 1e-6 * lhs.abs().max(1.0),
            "{lhs} vs {rhs}"
        );
    }
}
