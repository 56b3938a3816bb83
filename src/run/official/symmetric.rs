//! The objects the authors' code scores as symmetric, and the `data.symmetric_objects` an imported run
//! needs to be scored as they scored it.

use crate::bop::Dataset;
use crate::error::Result;

/// The objects that the authors' code scores with ADD-S (`idx2symmetry` other than `none`): those of their
/// `utils/YCBV_parameter.py` where `data_dir` (`data_loader.args.data_dir`) names YCB-V, as their
/// `get_param` decides by `YCBV` in it, else those of `utils/LM_parameter.py` (LM and LM-O). Their YCB-V
/// set is BOP's without object 14, whose `models_info.json` lists a continuous symmetry.
pub fn authors_symmetric_objects(data_dir: &str) -> &'static [u32] {
    if data_dir.contains("YCBV") {
        &[1, 13, 16, 18, 19, 20, 21]
    } else {
        &[10, 11]
    }
}

/// The `data.symmetric_objects` of an imported run of `objects` on `dataset`, trained with `data_dir`:
/// the authors' symmetric objects among `objects` where they differ from those `dataset`'s
/// `models_info.json` lists symmetries for, else `None` (the default is theirs). `None` too when the
/// checkpoint's config gives no `data_dir`.
pub fn imported_symmetric_objects(
    data_dir: Option<&str>,
    dataset: &Dataset,
    objects: &[u32],
) -> Result<Option<Vec<u32>>> {
    let Some(data_dir) = data_dir else { return Ok(None) };
    let authors = authors_symmetric_objects(data_dir);
    let (mut theirs, mut listed) = (Vec::new(), Vec::new());
    for &id in objects {
        if authors.contains(&id) {
            theirs.push(id);
        }
        if dataset.model_info(id)?.is_symmetric() {
            listed.push(id);
        }
    }
    theirs.sort_unstable();
    listed.sort_unstable();
    Ok((theirs != listed).then_some(theirs))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_import_sets_the_authors_symmetric_objects_where_they_differ_from_models_info() {
        assert_eq!(authors_symmetric_objects("Dataset/YCBV"), &[1, 13, 16, 18, 19, 20, 21]);
        assert_eq!(authors_symmetric_objects("Dataset/LINEMOD"), &[10, 11]);
        // bop_tiny lists symmetries for object 2 only.
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/bop_tiny");
        let dataset = Dataset::open(&root).unwrap();
        let set =
            |dir: Option<&str>, objects: &[u32]| imported_symmetric_objects(dir, &dataset, objects).unwrap();
        assert_eq!(
            set(Some("Dataset/LINEMOD"), &[1, 2]),
            Some(vec![]),
            "LM's code scores neither with ADD-S"
        );
        assert_eq!(set(Some("Dataset/YCBV"), &[1, 2]), Some(vec![1]));
        assert_eq!(set(Some("Dataset/LINEMOD"), &[1]), None, "the same set as models_info's");
        assert_eq!(set(None, &[1, 2]), None, "no data_dir: models_info's");
    }
}
