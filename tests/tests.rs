//! The integration tests, in one binary so that the test build links once: one module per area, sharing
//! the helpers in `support`.

mod support;

mod bad_input;
mod batch_logs;
mod bop19;
mod bop24;
mod bop_reader;
mod carve;
mod cascade;
mod checkpoint;
mod config;
mod crop;
mod cuda;
mod cuda_on_host;
mod data_pipeline;
mod eval_estimates;
mod exit_codes;
mod grid;
mod hardening;
mod inference;
mod layers;
mod limits;
mod loss;
mod metrics;
mod nn_adam;
mod nn_ops;
mod nn_resnet;
mod non_finite;
mod official;
mod official_import;
mod official_import_guards;
mod official_mesh;
mod pose_ops;
mod predict;
mod predict_outputs;
mod preflight;
mod projector;
mod render;
mod run_folder;
mod symmetric_loss;
mod synth;
mod synth_gt_scores;
mod train_policy;
mod train_resume;
mod viz;
