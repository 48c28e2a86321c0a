//! What the CPU training kernels (`flex_batchnorm`, `flex_max_pool`, `flex_depthwise`) share:
//! where they apply, and moving values in and out of burn flex's tensors.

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

/// The values of a flex `f32` tensor in row-major order: borrowed, or for a strided view (a
/// channel slice of a concatenation's gradient, say) in the one contiguous copy burn makes of it.
pub(crate) enum Values<'a> {
    Borrowed(&'a [f32]),
    Contiguous(FlexTensor),
}

impl std::ops::Deref for Values<'_> {
    type Target = [f32];

    fn deref(&self) -> &[f32] {
        match self {
            Values::Borrowed(s) => s,
            Values::Contiguous(t) => t.as_slice::<f32>().expect("a contiguous f32 tensor"),
        }
    }
}

impl Values<'_> {
    pub(crate) fn into_owned(self) -> Vec<f32> {
        self.to_vec()
    }
}

/// The values of a flex `f32` tensor in row-major order (a copy only if it is a strided view).
pub(crate) fn f32_values(t: &FlexTensor) -> Values<'_> {
    match t.as_slice::<f32>() {
        Some(s) => Values::Borrowed(s),
        None => Values::Contiguous(t.to_contiguous()),
    }
}

/// A flex tensor of `shape` holding `values` (no copy).
pub(crate) fn from_values(values: Vec<f32>, shape: &[usize]) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(values, shape.to_vec()))
}
