//! The forms of BOP JSON values that the BOP toolkit accepts beyond the flat ones it writes: matrices and
//! vectors as nested lists (what `json.dump(R.tolist())` writes; the toolkit's loaders reshape them) and
//! ids written as integral floats (`1.0`). A value of any other form is refused naming the form expected
//! (the reader of the file names the field).

use serde::de::Error as _;
use serde::{Deserialize, Deserializer};
use serde_json::Value;

/// `N` numbers, as a flat list or as nested lists of numbers read row by row (`[[a, b, c], …]`).
fn numbers<const N: usize>(value: &Value, form: &str) -> Result<[f64; N], String> {
    let mut out = Vec::with_capacity(N);
    let expected = || format!("expected {N} numbers, {form} (a flat list or a nested one), found {value}");
    fn flatten(v: &Value, out: &mut Vec<f64>, depth: usize) -> bool {
        match v {
            Value::Number(n) => n.as_f64().map(|x| out.push(x)).is_some(),
            Value::Array(items) if depth < 3 => items.iter().all(|i| flatten(i, out, depth + 1)),
            _ => false,
        }
    }
    if !matches!(value, Value::Array(_)) || !flatten(value, &mut out, 0) {
        return Err(expected());
    }
    out.try_into().map_err(|_| expected())
}

/// Reads `N` numbers (see [`numbers`]).
fn read<'de, D: Deserializer<'de>, const N: usize>(d: D, form: &str) -> Result<[f64; N], D::Error> {
    numbers(&Value::deserialize(d)?, form).map_err(D::Error::custom)
}

/// `cam_R_m2c`: a rotation, 9 numbers row-major.
pub(super) fn cam_r_m2c<'de, D: Deserializer<'de>>(d: D) -> Result<[f64; 9], D::Error> {
    read(d, "row-major 3×3")
}

/// `cam_t_m2c`: a translation, 3 numbers in mm.
pub(super) fn cam_t_m2c<'de, D: Deserializer<'de>>(d: D) -> Result<[f64; 3], D::Error> {
    read(d, "x y z in mm")
}

/// `cam_K`: the intrinsics, 9 numbers row-major.
pub(super) fn cam_k<'de, D: Deserializer<'de>>(d: D) -> Result<[f64; 9], D::Error> {
    read(d, "row-major 3×3 [fx, 0, cx, 0, fy, cy, 0, 0, 1]")
}

/// `N` numbers of an optional field, `None` for `null`.
fn optional<const N: usize>(value: Value, form: &str) -> Result<Option<[f64; N]>, String> {
    (!value.is_null()).then(|| numbers(&value, form)).transpose()
}

/// `cam_R_w2c`, when present (and not `null`): 9 numbers row-major.
pub(super) fn cam_r_w2c<'de, D: Deserializer<'de>>(d: D) -> Result<Option<[f64; 9]>, D::Error> {
    optional(Value::deserialize(d)?, "row-major 3×3").map_err(D::Error::custom)
}

/// `cam_t_w2c`, when present (and not `null`): 3 numbers in mm.
pub(super) fn cam_t_w2c<'de, D: Deserializer<'de>>(d: D) -> Result<Option<[f64; 3]>, D::Error> {
    optional(Value::deserialize(d)?, "x y z in mm").map_err(D::Error::custom)
}

/// `symmetries_discrete`: a list of 4×4 transforms, each 16 numbers row-major.
pub(super) fn symmetries_discrete<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<[f64; 16]>, D::Error> {
    let list = match Value::deserialize(d)? {
        Value::Array(items) => items,
        other => return Err(D::Error::custom(format!("expected a list of 4×4 transforms, found {other}"))),
    };
    let form = "row-major 4×4 with the translation in mm";
    list.iter()
        .enumerate()
        .map(|(k, m)| numbers(m, form).map_err(|e| D::Error::custom(format!("transform [{k}]: {e}"))))
        .collect()
}

/// `obj_id`: a whole number, also when written as an integral float (`1.0`).
pub(super) fn obj_id<'de, D: Deserializer<'de>>(d: D) -> Result<u32, D::Error> {
    let value = Value::deserialize(d)?;
    value
        .as_u64()
        .or_else(|| value.as_f64().filter(|x| x.fract() == 0.0 && *x >= 0.0).map(|x| x as u64))
        .and_then(|id| u32::try_from(id).ok())
        .ok_or_else(|| D::Error::custom(format!("expected an object id (a whole number), found {value}")))
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn flat_and_nested_lists_read_alike_and_other_forms_name_the_form_expected() {
        let flat: [f64; 9] = numbers(&json!([1, 2, 3, 4, 5, 6, 7, 8, 9]), "row-major 3×3").unwrap();
        let nested = numbers(&json!([[1, 2, 3], [4, 5, 6], [7, 8, 9]]), "row-major 3×3").unwrap();
        assert_eq!(flat, nested);
        let column: [f64; 3] = numbers(&json!([[1.5], [2], [3]]), "x y z").unwrap();
        assert_eq!(column, [1.5, 2.0, 3.0]);
        assert_eq!(optional::<3>(json!(null), "x y z"), Ok(None));
        assert_eq!(optional::<3>(json!([[1], [2], [3]]), "x y z"), Ok(Some([1.0, 2.0, 3.0])));
        for bad in [json!([1, 2]), json!("1 2 3"), json!([[1, 2], "3"]), json!(null)] {
            let err = numbers::<3>(&bad, "x y z in mm").unwrap_err();
            assert!(err.starts_with("expected 3 numbers, x y z in mm"), "{err}");
        }
    }

    #[test]
    fn object_ids_may_be_integral_floats() {
        let id = |v: Value| obj_id(v).map_err(|e| e.to_string());
        assert_eq!(id(json!(7)), Ok(7));
        assert_eq!(id(json!(7.0)), Ok(7));
        for bad in [json!(1.5), json!(-1), json!("1"), json!(1e12)] {
            assert!(id(bad).unwrap_err().starts_with("expected an object id"));
        }
    }
}
