//! `dprost demo`: the main job end to end on the bundled synthetic data — make the data if missing, carve
//! every object, train with the demo config, and evaluate the trained cascade on the demo test split.

use crate::bop::{Dataset, GtBox};
use crate::config::TrainConfig;
use crate::error::{Error, Result};
use crate::evaluation::{EvalOptions, TargetSelection};
use crate::inference::trained::TrainedRefiner;
use crate::inference::{BoxSource, RunReportOptions};
use crate::pictures::PictureOptions;
use crate::reference::{carve_planned, plan_references, reference_path, CarveOptions};
use crate::run::checkpoint::Slot;
use crate::run::load::{ModelSource, TrainedCascade};
use crate::synth::{ensure_demo_data, SynthConfig};
use crate::train::{device, open_or_resume, train, Existing, Start, StopReason, TrainOptions, TrainSummary};
use crate::util::progress::note;
use crate::workflow::eval_run::{evaluate_refiner, EvalRunConfig, EvalRunOutput};
use std::path::{Path, PathBuf};

/// The demo config (`configs/demo.json`), built into the binary.
pub const DEMO_CONFIG: &str = include_str!("../../configs/demo.json");

/// The demo config with `overrides` applied, read as if it were `configs/demo.json` of the working folder:
/// the data go to `data/demo` and the run to `runs/demo` under the working folder, wherever the binary was
/// built or installed.
pub fn demo_config(overrides: &[String]) -> Result<TrainConfig> {
    let mut value: serde_json::Value = serde_json::from_str(DEMO_CONFIG)
        .map_err(|e| Error::config("the built-in configs/demo.json", e.to_string()))?;
    for o in overrides {
        crate::config::apply_override(&mut value, o)?;
    }
    let mut config = TrainConfig::from_value(value, "configs/demo.json")?;
    config.resolve_paths(Path::new("configs"))?;
    config.validate()?;
    Ok(config)
}

/// How the demo runs.
#[derive(Debug, Clone)]
pub struct DemoOptions {
    /// The training config.
    pub config: TrainConfig,
    /// Where the evaluation goes (results CSV, reports, pictures).
    pub out: PathBuf,
    /// Number of test images drawn.
    pub pictures: usize,
    /// Passed to training (Ctrl-C flag).
    pub train: TrainOptions,
}

/// What the demo did.
#[derive(Debug, Clone)]
pub struct DemoSummary {
    /// The dataset folder.
    pub data: PathBuf,
    /// The run directory.
    pub run_dir: PathBuf,
    /// The training summary, when training ran in this invocation.
    pub training: Option<TrainSummary>,
    /// The evaluation; `None` when Ctrl-C stopped the training (run the demo again to continue).
    pub eval: Option<EvalRunOutput>,
}

/// Runs the demo. The data are generated only when missing, objects carved only when their reference is
/// missing, and a finished run in the run directory is reused (an unfinished one is resumed).
pub fn run_demo(opts: &DemoOptions) -> Result<DemoSummary> {
    let config = &opts.config;
    // An unusable device fails here, before any data are made.
    let dev = device(config.device()?, "run.device")?;
    note(&format!("demo: the dataset in {}", config.data.root.display()));
    let data = ensure_demo_data(&config.data.root, &SynthConfig::demo_default())?;
    let dataset = Dataset::open(&data)?;
    let objects =
        if config.data.objects.is_empty() { dataset.object_ids() } else { config.data.objects.clone() };
    let carve = CarveOptions {
        split: config.data.real.split.clone(),
        lists: config.data.real.list_files(),
        ..CarveOptions::default()
    };
    let missing: Vec<u32> = objects
        .iter()
        .copied()
        .filter(|&id| !reference_path(&config.data.reference_dir, id).is_file())
        .collect();
    if !missing.is_empty() {
        note(&format!("demo: carving the references of objects {missing:?}"));
        let plans = plan_references(&dataset, &missing, &carve)?;
        crate::util::fs::create_dir_all(&config.data.reference_dir)?;
        let bar = crate::util::progress::bar(plans.len() as u64, "carve");
        for plan in &plans {
            let path = reference_path(&config.data.reference_dir, plan.obj_id);
            carve_planned(&dataset, plan, &carve)?.feature.save(&path)?;
            bar.inc(1);
        }
        bar.finish_and_clear();
    }

    let run_root = config.run.dir.clone().unwrap_or_else(|| PathBuf::from("runs").join("demo"));
    note(&format!("demo: training in {}", run_root.display()));
    let opened = open_or_resume(&run_root, config, Existing::Continue)?;
    let training = match opened.start {
        Start::Finished => None,
        _ => Some(train(config, &opened.run, opened.resume(), &opts.train)?),
    };
    if training.as_ref().is_some_and(|s| s.stopped != StopReason::Finished) {
        return Ok(DemoSummary { data, run_dir: run_root, training, eval: None });
    }
    note(&format!("demo: evaluating on the test split into {}", opts.out.display()));

    let source = ModelSource::Run { dir: run_root.clone(), slot: Slot::Best };
    let refiner = TrainedRefiner::new(TrainedCascade::open(&source, &dataset, &dev)?, &dev);
    let cfg = EvalRunConfig {
        split: "test".into(),
        boxes: BoxSource::Gt { kind: GtBox::BboxObj, noise: config.data.box_noise, seed: config.run.seed },
        batch_size: 16,
        stages: None,
        pictures: opts.pictures,
        picture_options: PictureOptions::default(),
        report: RunReportOptions {
            method: "dprost".into(),
            dataset_name: "demo".into(),
            eval: EvalOptions { targets: TargetSelection::Default, ..EvalOptions::default() },
        },
    };
    let eval = evaluate_refiner(&refiner, &dataset, &cfg, &opts.out)?;
    Ok(DemoSummary { data, run_dir: run_root, training, eval: Some(eval) })
}
