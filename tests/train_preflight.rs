//! `train`'s pre-flight reports every problem at once: bad images of the training data and of
//! `validation.test_split`, and bad or missing reference features, in one list before the first step.

use crate::support;

use dprost::config::Projector;
use dprost::run::checkpoint::Slot;
use dprost::run::run_dir::RunDir;
use dprost::train::{train, TrainOptions};
use dprost::Error;

#[test]
fn bad_images_and_a_missing_reference_are_reported_in_one_list() {
    let (dir, root) = support::copy_fixture("bop_tiny");
    std::fs::remove_file(root.join("train/000001/rgb/000003.png")).unwrap();
    std::fs::remove_file(root.join("test/000002/rgb/000000.png")).unwrap();
    let mut config = support::tiny_train_config();
    config.data.root = root.clone();
    config.data.objects = vec![1];
    config.data.n_pbr = 0;
    config.validation.test_split = Some("test".into());
    config.model.projector = Projector::Fused;
    config.data.reference_dir = dir.path().join("no-references");
    let run = RunDir::create(&dir.path().join("run"), &config).unwrap();
    let err = train(&config, &run, false, &TrainOptions::default()).unwrap_err();
    let Error::Problems { what, problems, total } = &err else { panic!("expected one list, got {err}") };
    assert_eq!((what.as_str(), *total), ("the pre-flight", 3), "{err}");
    let text: Vec<String> = problems.iter().map(|p| p.to_string()).collect();
    assert!(text.iter().any(|p| p.contains("train/000001/rgb/000003.png")), "{err}");
    assert!(text.iter().any(|p| p.contains("test/000002/rgb/000000.png")), "{err}");
    assert!(text.iter().any(|p| p.contains("obj_000001.safetensors") && p.contains("dprost carve")), "{err}");
    assert!(run.checkpoints().load(Slot::Last).unwrap().is_none());
}
