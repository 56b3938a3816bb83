//! `dprost demo`: the main job end to end on the bundled synthetic data — make the data if missing, carve
//! every object, train with the demo config, and evaluate the trained cascade on the demo test split.

use crate::bop::{read_split_list, Dataset, GtBox};
use crate::config::{default_run_dir, ConfigSource, TrainConfig};
use crate::error::{Error, Result};
use crate::evaluation::{EvalOptions, TargetSelection, STAGING_DIR};
use crate::inference::{check_batch_size, load_refiner_set, BoxSource, ModelFiles, RunReportOptions};
use crate::pictures::PictureOptions;
use crate::reference::{
    carve_planned, freshness, plan_references, reference_path, remove_stale_temps, write_missing_preview,
    CarveOptions, Freshness, NRefSetting,
};
use crate::run::lock::RunLock;
use crate::run::run_dir::{RunDir, CONFIG_JSON};
use crate::synth::objects::ObjectSet;
use crate::synth::{ensure_demo_data, SynthConfig};
use crate::train::signal::what_an_exit_keeps_of;
use crate::train::{
    open_or_resume, run_differences, train, Existing, Start, StopReason, TrainOptions, TrainSummary,
};
use crate::util::fs::read_json;
use crate::util::progress::note;
use crate::util::signal::StopFlag;
use crate::workflow::eval_run::{
    describe_models, evaluate_refiner, with_models_symmetric, EvalRunConfig, EvalRunOutput,
};
use std::path::{Path, PathBuf};

/// The demo config (`configs/demo.json`), built into the binary.
pub const DEMO_CONFIG: &str = include_str!("../../configs/demo.json");

/// The file the built-in demo config stands for, under the working folder.
pub const DEMO_CONFIG_FILE: &str = "configs/demo.json";

/// The demo's run folder by default: `runs/demo` under the working folder, as for a config file
/// [`DEMO_CONFIG_FILE`] ([`default_run_dir`]).
pub fn default_demo_run_dir() -> PathBuf {
    default_run_dir(Path::new(DEMO_CONFIG_FILE))
}

/// The folder the demo evaluates into by default, beside its run folder: `runs/demo-eval`.
pub fn default_demo_eval_dir() -> PathBuf {
    let run = default_demo_run_dir();
    let name = format!("{}-eval", run.file_name().map_or("demo".into(), |n| n.to_string_lossy()));
    run.with_file_name(name)
}

/// The demo config with `overrides` applied, read as if it were [`DEMO_CONFIG_FILE`] of the working folder
/// ([`ConfigSource::Text`]): the data go to `data/demo` and the run to `runs/demo` under the working folder,
/// wherever the binary was built or installed. The config's own relative paths resolve against `configs/`,
/// those `overrides` give (typed on the command line) against the working folder.
pub fn demo_config(overrides: &[String]) -> Result<TrainConfig> {
    let base = Path::new(DEMO_CONFIG_FILE).parent().unwrap_or(Path::new("."));
    TrainConfig::from_source(
        ConfigSource::Text { text: DEMO_CONFIG, name: DEMO_CONFIG_FILE, base },
        overrides,
    )
}

/// The splits the demo data hold.
const DEMO_SPLITS: [&str; 3] = ["train", "test", "train_pbr"];

/// How the demo runs.
#[derive(Debug, Clone)]
pub struct DemoOptions {
    /// The training config.
    pub config: TrainConfig,
    /// Where the evaluation goes (results CSV, reports, pictures).
    pub out: PathBuf,
    /// Number of test images drawn.
    pub pictures: usize,
    /// Crops per forward pass of the evaluation (`--batch-size`, 1 to
    /// [`crate::inference::MAX_BATCH_SIZE`]).
    pub batch_size: usize,
    /// Passed to training (Ctrl-C flag).
    pub train: TrainOptions,
    /// The command line that runs this demo again, with its flags, for the messages that say how to go on.
    pub command: String,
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

/// Checks the config's objects (those trained and those symmetric) and splits against what the demo data hold (the built-in objects and
/// [`DEMO_SPLITS`]), and reads its split lists, so that a config they cannot serve fails before any data
/// are made.
fn check_against_demo_data(config: &TrainConfig) -> Result<()> {
    let ids = ObjectSet::builtin().ids();
    if let Some(id) = config.data.objects.iter().find(|id| !ids.contains(id)) {
        return Err(Error::data(
            "data.objects (--set)",
            format!("object {id} is not one of the demo data's objects {ids:?}"),
        ));
    }
    let symmetric = config.data.symmetric_objects.as_deref().unwrap_or_default();
    if let Some(id) = symmetric.iter().find(|id| !ids.contains(id)) {
        return Err(Error::config(
            "data.symmetric_objects (--set)",
            format!("object {id} is not one of the demo data's objects {ids:?}"),
        ));
    }
    let pbr = config.data.n_pbr > 0;
    let splits = [
        ("data.real.split", config.data.real.root.is_none().then_some(&config.data.real.split)),
        ("data.pbr.split", (pbr && config.data.pbr.root.is_none()).then_some(&config.data.pbr.split)),
        ("validation.test_split", config.validation.test_split.as_ref()),
    ];
    for (key, split) in splits {
        if let Some(split) = split.filter(|s| !DEMO_SPLITS.contains(&s.as_str())) {
            return Err(Error::data(
                format!("{key} (--set)"),
                format!("split '{split}' is not one of the demo data's splits {DEMO_SPLITS:?}"),
            ));
        }
    }
    let lists = [("data.real.lists", &config.data.real), ("data.pbr.lists", &config.data.pbr)];
    for (key, split) in lists {
        for list in split.list_files() {
            read_split_list(&list.path, list.scene).map_err(|e| e.from_config_key(key))?;
        }
    }
    Ok(())
}

/// Refuses, before any data are made, a run folder that holds a run of another config, saying how to go on.
fn check_run_dir(dir: &Path, config: &TrainConfig) -> Result<()> {
    let differences = run_differences(dir, config)?;
    if differences.is_empty() {
        return Ok(());
    }
    Err(Error::checkpoint(
        dir,
        format!(
            "holds a demo run of another config ({}): {}; the command that made it, with the same --set \
             flags, continues it; to run this config, give it another --run-dir (and --out), or remove {} \
             (its run is lost) and run this command again",
            dir.join(CONFIG_JSON).display(),
            differences.join("; "),
            dir.display()
        ),
    ))
}

/// What a Ctrl-C that ends the demo in its evaluation keeps: the trained run (its step), and an evaluation
/// that `again` redoes.
pub fn evaluation_exit_note(run: &RunDir, out: &Path, again: &str) -> String {
    let step =
        read_json::<TrainSummary>(&run.summary_path()).map_or_else(|_| "?".into(), |s| s.steps.to_string());
    format!(
        "training finished at step {step} (the run in {}); the evaluation into {} was stopped (an earlier \
         evaluation there is kept whole; what this one wrote is in its {STAGING_DIR} folder, which the next \
         removes): {again} evaluates again",
        run.root().display(),
        out.display()
    )
}

/// Runs the demo in its run folder (`run.dir`, else [`default_demo_run_dir`]) under the folder's lock, held
/// from the first check to the end of the evaluation: one process a folder, and a demo that fails before
/// training leaves a folder that was missing or empty as it was ([`RunLock::release_after`]). The data are
/// generated only when missing, objects carved only when their reference is missing or carved otherwise
/// ([`carve_stale`]), and a finished run in the run directory is reused (an unfinished one is resumed). The
/// batch size, the device, the config's objects, splits and split lists and the run folder are checked
/// before any data are made; a Ctrl-C that ends it says what each phase keeps and that `opts.command` goes
/// on.
pub fn run_demo(opts: &DemoOptions) -> Result<DemoSummary> {
    let run_root = opts.config.run.dir.clone().unwrap_or_else(default_demo_run_dir);
    let lock = RunLock::acquire(&run_root)?;
    lock.release_after(run_demo_locked(opts, run_root))
}

/// [`run_demo`] in the locked run folder `run_root`.
fn run_demo_locked(opts: &DemoOptions, run_root: PathBuf) -> Result<DemoSummary> {
    let config = &opts.config;
    check_batch_size(opts.batch_size)?;
    let dev = crate::backend::device(config.device()?, "run.device")?;
    check_against_demo_data(config)?;
    check_run_dir(&run_root, config)?;
    let stop = &opts.train.stop;
    let again = format!("the same command (`{}`)", opts.command);
    let root = config.data.root.clone();
    let hint = again.clone();
    stop.set_exit_note(move || {
        format!("the demo data in {} were cut off: {hint} makes them anew", root.display())
    });
    note(&format!("demo: the dataset in {}", config.data.root.display()));
    let data = ensure_demo_data(&config.data.root, &SynthConfig::demo_default(), "--data")?;
    let dataset = Dataset::open(&data)?;
    let objects =
        if config.data.objects.is_empty() { dataset.object_ids() } else { config.data.objects.clone() };
    carve_stale(&dataset, &config.data.reference_dir, &objects, &demo_carving(config), stop, &again)?;

    note(&format!("demo: training in {}", run_root.display()));
    let opened = open_or_resume(&run_root, config, Existing::Continue)?;
    let (run, hint) = (opened.run.clone(), again.clone());
    stop.set_exit_note(move || what_an_exit_keeps_of(&run, &hint));
    let training = match opened.start {
        Start::Finished => None,
        _ => Some(train(config, &opened.run, opened.resume(), &opts.train)?),
    };
    if training.as_ref().is_some_and(|s| s.stopped != StopReason::Finished) {
        return Ok(DemoSummary { data, run_dir: run_root, training, eval: None });
    }
    note(&format!("demo: evaluating on the test split into {}", opts.out.display()));
    let (run, out) = (opened.run.clone(), opts.out.clone());
    stop.set_exit_note(move || evaluation_exit_note(&run, &out, &again));

    let files = [ModelFiles::run(&run_root)];
    let mut cfg = EvalRunConfig {
        split: "test".into(),
        boxes: BoxSource::Gt { kind: GtBox::BboxObj, noise: config.data.box_noise, seed: config.run.seed },
        batch_size: opts.batch_size,
        stages: None,
        pictures: opts.pictures,
        picture_options: PictureOptions::default(),
        report: RunReportOptions {
            method: "dprost".into(),
            dataset_name: "demo".into(),
            model: describe_models(&files),
            eval: EvalOptions { targets: TargetSelection::Default, ..EvalOptions::default() },
        },
    };
    let refiner = load_refiner_set(&files, &dataset, &dev, cfg.batch_size)?;
    cfg.report.eval = with_models_symmetric(cfg.report.eval, &refiner, &dataset)?;
    let eval = evaluate_refiner(&refiner, &dataset, &cfg, &opts.out)?;
    Ok(DemoSummary { data, run_dir: run_root, training, eval: Some(eval) })
}

/// The carving of the demo's references: the paper's settings, from the views of the config's real split
/// and lists.
fn demo_carving(config: &TrainConfig) -> CarveOptions {
    let default = CarveOptions::default();
    CarveOptions {
        split: config.data.real.split.clone(),
        lists: config.data.real.list_files(),
        n_ref_setting: NRefSetting::Fixed(format!(
            "the demo carves {} views of each object; give data.real.split or data.real.lists (--set) with \
             more views of it",
            default.n_ref
        )),
        ..default
    }
}

/// Carves into `dir` the references of `objects` that are missing there or were carved otherwise than
/// `carve` says (then again), and keeps those that are up to date (a file written before references
/// recorded their carving is kept where its views, S and conventions agree), saying which in the progress
/// output, and writes the preview of a kept one that has none (one written before previews were, from the
/// reference and its views, without carving); returns each object's state before. Each carved object's preview is written before its reference
/// ([`crate::reference::Carved::write_into`]), and a reference is there only once complete (temporary files
/// a cut-off carving left are removed first); `stop` is told what a Ctrl-C keeps and that `again` goes on.
pub fn carve_stale(
    dataset: &Dataset,
    dir: &Path,
    objects: &[u32],
    carve: &CarveOptions,
    stop: &StopFlag,
    again: &str,
) -> Result<Vec<(u32, Freshness)>> {
    remove_stale_temps(dir)?;
    let plans = plan_references(dataset, objects, carve)?;
    let mut states = Vec::with_capacity(plans.len());
    let mut todo = Vec::new();
    for plan in &plans {
        let path = reference_path(dir, plan.obj_id);
        let id = plan.obj_id;
        let state = freshness(&path, plan, dataset.radius(id)?, carve).unwrap_or_else(|e| {
            Freshness::Stale(vec![format!("into a file that cannot be read as a reference now ({e})")])
        });
        match &state {
            Freshness::Current => {
                note(&format!("demo: object {id}'s reference {} is up to date", path.display()))
            }
            Freshness::Unrecorded => note(&format!(
                "demo: object {id}'s reference {} predates the carving record; its views, S and conventions \
                 agree, so it is kept (remove it to carve it again with the record)",
                path.display()
            )),
            Freshness::Stale(differs) => {
                note(&format!(
                    "demo: object {id}'s reference {} was carved {}: carving it again",
                    path.display(),
                    differs.join("; ")
                ));
                todo.push(plan);
            }
            Freshness::Missing => todo.push(plan),
        }
        if matches!(state, Freshness::Current | Freshness::Unrecorded) {
            if let Some(preview) = write_missing_preview(dataset, dir, plan, carve)? {
                note(&format!(
                    "demo: object {id}'s kept reference had no preview: wrote {}",
                    preview.display()
                ));
            }
        }
        states.push((id, state));
    }
    if todo.is_empty() {
        return Ok(states);
    }
    let ids: Vec<u32> = todo.iter().map(|p| p.obj_id).collect();
    note(&format!("demo: carving the references of objects {ids:?}"));
    crate::util::fs::create_dir_all(dir)?;
    let bar = crate::util::progress::bar(todo.len() as u64, "carve");
    for plan in todo {
        let (folder, id, again) = (dir.to_path_buf(), plan.obj_id, again.to_string());
        stop.set_exit_note(move || {
            format!(
                "the demo data are complete, and the references carved so far in {}; object {id}'s is not \
                 written: {again} carves the rest",
                folder.display()
            )
        });
        carve_planned(dataset, plan, carve)?.write_into(dir)?;
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(states)
}
