//! The training data pipeline over the BOP reader: instance selection and the validation hold-out, the
//! pre-flight of every image a run reads, noisy boxes and zoom-in crops, optional photometric augmentation,
//! seeded batch plans, and a loader that prepares batches on worker threads ahead of the training loop.

pub mod augment;
pub mod loader;
pub mod preflight;
pub mod sample;
pub mod set;
pub mod tensors;

pub use loader::{make_batch, plan_epoch, plan_validation, Batch, BatchPlan, Loader};
pub use preflight::{check_training_images, PreflightReport};
pub use sample::{noisy_box, Sample};
pub use set::{Source, SymmetricSet, TrainingSet};
pub use tensors::BatchTensors;
