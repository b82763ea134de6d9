//! What the kernels' tests share: seeded random tensors and gradients.

use candle_core::{DType, Device, Result, Tensor};

/// A small seeded generator for test inputs (SplitMix64's output function).
pub(crate) struct TestRng(u64);

impl TestRng {
    pub(crate) fn new(seed: u64) -> Self {
        Self(seed)
    }

    /// Uniform in [0, 1).
    pub(crate) fn next_f64(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
}

/// A tensor of `shape` with entries uniform in [−1, 1).
pub(crate) fn random(shape: &[usize], rng: &mut TestRng, dtype: DType) -> Tensor {
    let n: usize = shape.iter().product();
    let v: Vec<f64> = (0..n).map(|_| 2.0 * rng.next_f64() - 1.0).collect();
    Tensor::from_vec(v, shape, &Device::Cpu).unwrap().to_dtype(dtype).unwrap()
}

/// The gradients of `loss` with respect to `params` (zeros where none flows).
pub(crate) fn grads(loss: &Tensor, params: &[Tensor]) -> Result<Vec<Tensor>> {
    let store = loss.backward()?;
    params.iter().map(|p| store.get(p).map_or_else(|| p.zeros_like(), |g| Ok(g.clone()))).collect()
}
