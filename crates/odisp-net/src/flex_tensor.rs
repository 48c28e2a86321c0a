//! What the CPU training kernels (`flex_batchnorm`, `flex_max_pool`, `flex_depthwise`) share:
//! where they apply, and moving values in and out of burn flex's tensors.

use std::borrow::Cow;

use burn::backend::flex::FlexTensor;
use burn::backend::{DType, DispatchTensorKind, TensorMetadata};
use burn::tensor::{Tensor, TensorData};

/// Whether `x` holds `f32` values on a flex device: an autodiff one, or also a plain one when
/// `autodiff_only` is false.
pub(crate) fn on_flex_f32(x: &Tensor<4>, autodiff_only: bool) -> bool {
    let dispatch = x.clone().into_dispatch();
    let flex = match &dispatch.kind {
        DispatchTensorKind::Autodiff(inner) => matches!(**inner, DispatchTensorKind::Flex(_)),
        DispatchTensorKind::Flex(_) => !autodiff_only,
        // other backends exist in builds with their features
        #[allow(unreachable_patterns)]
        _ => false,
    };
    flex && dispatch.kind.dtype() == DType::F32
}

/// The values of a flex `f32` tensor in row-major order (a copy only if it is a strided view).
pub(crate) fn f32_values(t: &FlexTensor) -> Cow<'_, [f32]> {
    match t.as_slice::<f32>() {
        Some(s) => Cow::Borrowed(s),
        None => Cow::Owned(
            t.to_contiguous()
                .as_slice::<f32>()
                .expect("a contiguous f32 tensor")
                .to_vec(),
        ),
    }
}

/// A flex tensor of `shape` holding `values` (no copy).
pub(crate) fn from_values(values: Vec<f32>, shape: &[usize]) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(values, shape.to_vec()))
}
