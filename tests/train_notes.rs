//! What `train` warns of at its start comes as the batch log's `[  t s] warning: …` lines, as its other
//! notes do, not as `tracing` WARN lines: a run without validation says how `best` is chosen and how to get
//! validation, an `optim.lr_drops` entry past the last epoch that it never happens, a reference carved from
//! view crops of another side than `data.crop_size` how to carve it from crops of that side.

use crate::support;

/// The stderr of a one-step run of the tiny config with the validation `fraction` and `lr_drops`.
fn one_step_stderr(fraction: f64, lr_drops: Vec<usize>) -> String {
    let dir = tempfile::tempdir().unwrap();
    let mut c = support::tiny_run_config(&dir.path().join("run"));
    c.validation.fraction = fraction;
    c.optim.lr_drops = lr_drops;
    let config = support::write_config(dir.path(), "c.json", &c);
    let ran = support::dprost(&["train", "--config", config.to_str().unwrap(), "--max-steps", "1"]);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    assert!(!ran.stderr.contains("WARN"), "no tracing line: {}", ran.stderr);
    ran.stderr
}

#[test]
fn a_run_without_validation_warns_how_best_is_chosen_and_how_to_validate() {
    let e = one_step_stderr(0.0, vec![]);
    let warning =
        "s] warning: validation.fraction = 0 holds out no image: `best` is the epoch with the lowest \
                   mean training loss (no validation runs); set validation.fraction (e.g. 0.1, over at least \
                   two images) to choose `best` by validation ADD(-S)@0.1d + Proj2D@5px\n";
    assert!(e.contains(warning), "{e}");
    let e = one_step_stderr(0.25, vec![]);
    assert!(!e.contains("warning: validation.fraction"), "a run with validation is not warned: {e}");
}

#[test]
fn an_lr_drop_past_the_last_epoch_is_a_progress_line() {
    let e = one_step_stderr(0.25, vec![0, 1, 5]);
    let warning =
        "s] warning: optim.lr_drops [1, 5] lie at or past optim.epochs = 1 (epochs count from 0): the \
                   learning rate does not drop there\n";
    assert!(e.contains(warning), "{e}");
    assert!(e.lines().all(|l| l.starts_with('[') || l.starts_with("run directory")), "{e}");
}

#[test]
fn a_reference_carved_from_smaller_crops_is_warned_of_once_with_the_carve_command() {
    use dprost::reference::{build_reference, reference_path, CarveOptions, ReferenceFeature};
    let dir = tempfile::tempdir().unwrap();
    let refs = dir.path().join("refs");
    std::fs::create_dir_all(&refs).unwrap();
    let mut c = support::tiny_run_config(&dir.path().join("run"));
    c.data.objects = vec![1, 2];
    c.model.projector = dprost::config::Projector::Fused;
    c.data.reference_dir = refs.clone();
    let ds = dprost::bop::Dataset::open(&c.data.root).unwrap();
    // Object 1's reference records its 16-pixel view crops, under the 32-pixel training crops; object 2's
    // predates the record: nothing to say.
    let opts = CarveOptions { n_ref: 8, size: 8, crop_size: 16, ..CarveOptions::default() };
    build_reference(&ds, 1, &opts).unwrap().save(&reference_path(&refs, 1)).unwrap();
    let unrecorded = ReferenceFeature {
        obj_id: 2,
        radius: ds.radius(2).unwrap(),
        size: 8,
        rgb: vec![0.5; 3 * 8 * 8 * 8],
        mask: vec![1.0; 8 * 8 * 8],
        views: vec![],
        compat: dprost::compat::Compat::Dprost,
    };
    unrecorded.save(&reference_path(&refs, 2)).unwrap();
    let config = support::write_config(dir.path(), "c.json", &c);
    let ran = support::dprost(&["train", "--config", config.to_str().unwrap(), "--max-steps", "1"]);
    assert_eq!(ran.code, Some(0), "{}", ran.stderr);
    let file = reference_path(&refs, 1);
    let warning = format!(
        "s] warning: {}: object 1's reference was carved from 16-pixel view crops, smaller than the 32-pixel \
         crops the model sees (data.crop_size), so it holds less detail than they do; it is used as it is, and \
         `dprost carve --dataset {} --obj-id 1 --out {} --split train --n-ref 8 --size 8 --crop-size 32 \
         --interp nearest` carves it from 32-pixel ones\n",
        file.display(),
        c.data.root.display(),
        refs.display()
    );
    assert!(ran.stderr.contains(&warning), "{warning}\n{}", ran.stderr);
    assert_eq!(ran.stderr.matches("view crops").count(), 1, "once, of object 1 alone: {}", ran.stderr);
}
