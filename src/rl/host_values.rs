//! Parameters edited as plain `f32` slices on the host: the learner's fused Adam and the Polyak
//! copies both update every weight in one loop instead of a chain of tensor operations.

use burn::tensor::{Tensor, TensorData};

/// `tensor`'s values edited in place on the host, as an untracked tensor on its device. When the
/// values are not f32 or `edit` fails, they are left as they were and the error is returned beside.
pub(crate) fn edit_values<const D: usize>(
    tensor: Tensor<D>,
    edit: impl FnOnce(&mut [f32]) -> Result<(), String>,
) -> (Tensor<D>, Result<(), String>) {
    let inner = tensor.inner();
    let device = inner.device();
    let mut values: TensorData = inner.into_data();
    let dtype = values.dtype();
    let result = match values.as_mut_slice::<f32>() {
        Ok(values) => edit(values),
        Err(_) => Err(format!("a parameter of {dtype:?}: only f32 is edited in place")),
    };
    (Tensor::from_inner(Tensor::from_data(values, &device)), result)
}
