//! The rules of a run, apart from the loop: when `last` is written, when validation runs, what an epoch
//! scores, when a score makes a new `best`; and how a run folder is entered.

use crate::support;

use dprost::run::run_dir::{RunDir, StageScore};
use dprost::train::policy::{epoch_score, is_new_best, validates_after, CheckpointPolicy};
use dprost::train::{open_or_resume, train, Existing, Start, TrainOptions};
use dprost::Error;

fn score(add: f64, proj: f64) -> StageScore {
    StageScore { add_01d: add, proj2d_5px: proj, re_deg: 10.0, te_mm: 5.0 }
}

#[test]
fn last_is_written_on_a_stop_and_every_n_steps() {
    let never = CheckpointPolicy { every_steps: 0 };
    assert!(!never.after_step(1, false) && !never.after_step(1000, false));
    assert!(never.after_step(7, true), "a stop always writes `last`");
    let every3 = CheckpointPolicy { every_steps: 3 };
    let written: Vec<u64> = (1..=10).filter(|&s| every3.after_step(s, false)).collect();
    assert_eq!(written, vec![3, 6, 9]);
    assert!(every3.after_step(4, true));
}

#[test]
fn validation_runs_every_n_epochs_and_after_the_last() {
    let after: Vec<usize> = (0..10).filter(|&e| validates_after(e, 4, 10)).collect();
    assert_eq!(after, vec![3, 7, 9], "epochs 4, 8 and the last (0-based 3, 7, 9)");
    assert_eq!((0..3).filter(|&e| validates_after(e, 1, 3)).count(), 3);
    assert!(validates_after(0, 0, 5), "every = 0 is read as every epoch");
}

#[test]
fn an_epoch_scores_by_its_last_stage_or_by_its_loss() {
    assert_eq!(epoch_score(Some(&score(0.5, 0.25)), true, 3.0), Some(0.75));
    assert_eq!(epoch_score(None, false, 3.0), Some(-3.0), "no validation part: minus the training loss");
    assert_eq!(epoch_score(None, true, 3.0), None, "validation skipped this epoch");
}

#[test]
fn only_a_strictly_better_score_makes_a_new_best() {
    assert!(is_new_best(None, -10.0), "the first score is the best so far");
    assert!(is_new_best(Some(0.5), 0.6));
    assert!(!is_new_best(Some(0.5), 0.5), "a tie keeps the earlier checkpoint");
    assert!(!is_new_best(Some(0.5), 0.4));
}

#[test]
fn a_run_folder_is_created_refused_continued_or_finished() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("run");
    let mut config = support::tiny_train_config();
    config.data.objects = vec![1];
    config.model.stages = 1;
    let opened = open_or_resume(&root, &config, Existing::Refuse).unwrap();
    assert_eq!(opened.start, Start::Fresh);
    for existing in [Existing::Refuse, Existing::Continue] {
        let again = open_or_resume(&root, &config, existing).unwrap();
        assert_eq!(again.start, Start::Fresh, "no checkpoint yet: started again, whatever {existing:?} says");
    }
    let opts = TrainOptions { max_steps: Some(1), ..TrainOptions::default() };
    train(&config, &opened.run, false, &opts).unwrap();
    let err = open_or_resume(&root, &config, Existing::Refuse).unwrap_err();
    assert!(matches!(&err, Error::Checkpoint { msg, .. } if msg.contains("--resume")), "{err}");
    assert_eq!(open_or_resume(&root, &config, Existing::Continue).unwrap().start, Start::Resume);
    let mut workers = config.clone();
    workers.run.workers = 3;
    assert_eq!(open_or_resume(&root, &workers, Existing::Continue).unwrap().start, Start::Resume);
    let mut other = config.clone();
    other.optim.lr *= 2.0;
    let err = open_or_resume(&root, &other, Existing::Continue).unwrap_err();
    assert!(matches!(&err, Error::Checkpoint { msg, .. } if msg.contains("optim.lr: ")), "{err}");
    let (run, _) = RunDir::open(&root).unwrap();
    train(&config, &run, true, &TrainOptions::default()).unwrap();
    assert_eq!(open_or_resume(&root, &config, Existing::Continue).unwrap().start, Start::Finished);
}
