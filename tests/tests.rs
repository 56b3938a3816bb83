//! The integration tests, in one binary so that the test build links once: one module per area, sharing
//! the helpers in `support`.

mod support;

mod bad_input;
mod bop_reader;
mod carve;
mod cascade;
mod checkpoint;
mod config;
mod crop;
mod data_pipeline;
mod eval_estimates;
mod grid;
mod inference;
mod layers;
mod loss;
mod metrics;
mod nn_adam;
mod nn_ops;
mod nn_resnet;
mod official;
mod official_import;
mod pose_ops;
mod predict;
mod projector;
mod render;
mod symmetric_loss;
mod synth;
mod synth_gt_scores;
mod train_policy;
mod train_resume;
mod viz;
