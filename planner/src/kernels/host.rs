//! The host values of flex tensors: read in place where the storage is contiguous, and new flex
//! tensors from host values.

use burn::backend::flex::FlexTensor;
use burn::tensor::{DType, TensorData};

/// The f32 values of a flex tensor, in row-major order.
pub(crate) fn host(t: &FlexTensor) -> Option<Vec<f32>> {
    with_host(t, <[f32]>::to_vec)
}

/// `f` applied to the f32 values of a flex tensor in row-major order, without copying them
/// when the tensor is already contiguous.
pub(crate) fn with_host<R>(t: &FlexTensor, f: impl FnOnce(&[f32]) -> R) -> Option<R> {
    if t.dtype() != DType::F32 {
        return None;
    }
    let t = t.to_contiguous();
    t.as_slice::<f32>().map(f)
}

/// A flex tensor holding `values` in `shape`.
pub(crate) fn flex(values: Vec<f32>, shape: &[usize]) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(values, shape.to_vec()))
}
