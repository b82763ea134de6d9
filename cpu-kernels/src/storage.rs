//! Access to candle's CPU storage, shared by the ops: contiguous slices, 4-D
//! shapes and a tensor's data, each error naming the op and the operand.

use candle_core::{bail, CpuStorage, Layout, Result, Storage, Tensor, WithDType};

/// `$body` with the type `$t` standing for the element type of `$dtype`
/// (f32 or f64); any other dtype is an error naming the op `$op`.
macro_rules! on_dtype {
    ($dtype:expr, $op:expr, $t:ident => $body:expr) => {
        match $dtype {
            candle_core::DType::F32 => {
                type $t = f32;
                $body
            }
            candle_core::DType::F64 => {
                type $t = f64;
                $body
            }
            d => candle_core::bail!("{}: dtype {d:?} is not supported (f32, f64)", $op),
        }
    };
}
pub(crate) use on_dtype;

/// The contiguous data of a storage (`what`: the op and operand, for the error).
pub(crate) fn slice<'a, T: WithDType>(s: &'a CpuStorage, l: &Layout, what: &str) -> Result<&'a [T]> {
    let Some((a, b)) = l.contiguous_offsets() else { bail!("{what} is not contiguous") };
    Ok(&s.as_slice::<T>()?[a..b])
}

/// The four dimensions of a `[B, C, H, W]` layout.
pub(crate) fn dims4(l: &Layout, what: &str) -> Result<(usize, usize, usize, usize)> {
    match *l.dims() {
        [a, b, c, d] => Ok((a, b, c, d)),
        ref d => bail!("{what} has shape {d:?}, expected 4 dimensions [B, C, H, W]"),
    }
}

/// Run `f` on the contiguous CPU data of `t` (of dtype `T`; `op` names the op for the error).
pub(crate) fn with_data<T: WithDType, R>(t: &Tensor, op: &str, f: impl FnOnce(&[T]) -> R) -> Result<R> {
    let t = t.contiguous()?;
    let (s, l) = t.storage_and_layout();
    let Storage::Cpu(c) = &*s else { bail!("{op}: CPU tensors only") };
    Ok(f(slice(c, l, op)?))
}
