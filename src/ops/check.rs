//! Argument checks shared by the ops: shapes, dtypes and devices, with errors that name the argument.

use crate::{Error, Result};
use candle_core::{DType, Tensor};

/// Checks that `t` has rank `expected.len()` and the given sizes where `Some`; returns its dims.
///
/// `what` names the argument (e.g. `"grid::object_grid: r"`) and `pattern` the expected shape in words
/// (e.g. `"[B,3,3]"`), so the error says what was expected and what was found.
pub(crate) fn check_dims(
    t: &Tensor,
    what: &str,
    pattern: &str,
    expected: &[Option<usize>],
) -> Result<Vec<usize>> {
    let dims = t.dims().to_vec();
    let ok =
        dims.len() == expected.len() && dims.iter().zip(expected).all(|(d, e)| e.is_none_or(|e| *d == e));
    if ok {
        Ok(dims)
    } else {
        Err(Error::argument(what, format!("expected shape {pattern}, got {dims:?}")))
    }
}

/// Checks that `t` is f32 or f64 (the dtypes these ops support).
pub(crate) fn check_float(t: &Tensor, what: &str) -> Result<()> {
    match t.dtype() {
        DType::F32 | DType::F64 => Ok(()),
        other => Err(Error::argument(what, format!("expected dtype f32 or f64, got {other:?}"))),
    }
}

/// Checks that each named tensor has the dtype and device of `like`; `what` prefixes the names.
pub(crate) fn check_like(like: &Tensor, what: &str, tensors: &[(&Tensor, &str)]) -> Result<()> {
    for (x, name) in tensors {
        if x.dtype() != like.dtype() || !x.device().same_device(like.device()) {
            return Err(Error::argument(
                format!("{what}: {name}"),
                format!("expected the dtype {:?} and device of the other inputs", like.dtype()),
            ));
        }
    }
    Ok(())
}
