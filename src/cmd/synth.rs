//! `dprost synth`: write a synthetic BOP dataset, or (with `--make-objects`) the procedural objects.

use super::Outcome;
use anyhow::Context;
use clap::Args;
use dprost::synth::objects::ObjectSet;
use dprost::synth::{
    azimuth_problem, camera_fault, check_inputs, default_demo_dir, distance_problem, elevation_problem,
    ensure_demo_data, generate, prepare_output, SynthConfig, MAX_PBR_IMAGES, MAX_PER_OBJECT, NO_IMAGE,
};
use dprost::util::fs::read_json;
use dprost::util::signal::ctrlc_flag;
use std::path::PathBuf;

/// Arguments of `dprost synth`.
#[derive(Args)]
pub struct SynthArgs {
    /// Output folder of the dataset.
    #[arg(long, required_unless_present_any = ["make_objects", "demo"])]
    out: Option<PathBuf>,
    /// Folder with models_info.json (each object's diameter in mm, its symmetries) and obj_NNNNNN.ply for
    /// each object id N, triangle meshes in mm centred on their origin, +z up, front +x (default: the built-in
    /// procedural objects); a real-like scene's occluders are the other objects, so with one object there
    /// are none (README, "Your own objects").
    #[arg(long)]
    objects: Option<PathBuf>,
    /// Images per object in the real-like train split.
    #[arg(long, default_value_t = 50, value_parser = parse_per_object, allow_hyphen_values = true)]
    train: u32,
    /// Images per object in the real-like test split.
    #[arg(long, default_value_t = 200, value_parser = parse_per_object, allow_hyphen_values = true)]
    test: u32,
    /// Images in train_pbr.
    #[arg(long, default_value_t = 500, value_parser = parse_pbr, allow_hyphen_values = true)]
    pbr: u32,
    /// Camera elevation range of the real-like views, degrees above the table: MIN,MAX (within 0–90).
    #[arg(long, value_parser = parse_elevation, default_value = "15,75", allow_hyphen_values = true)]
    elevation: [f64; 2],
    /// Camera azimuth range of the real-like views, degrees from the object's front: MIN,MAX (0,360 = all
    /// around).
    #[arg(long, value_parser = parse_azimuth, default_value = "0,360", allow_hyphen_values = true)]
    azimuth: [f64; 2],
    /// Camera distance range of the real-like views, mm from the object: MIN,MAX (default 600,1000, for
    /// objects of about 50–300 mm; MIN must be beyond every object's radius); train_pbr's depths scale with it
    /// (0.75·MIN to 1.1·MAX, default 450–1100).
    #[arg(long, value_parser = parse_distance, allow_hyphen_values = true)]
    distance: Option<[f64; 2]>,
    /// A BOP camera.json (fx, fy, cx, cy, width, height; depth_scale optional) whose intrinsics and image size
    /// the images take (default: LINEMOD's 640 × 480 camera); its principal point must lie inside the image.
    #[arg(long)]
    camera: Option<PathBuf>,
    /// Random seed; the same seed gives byte-identical output.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Make the default demo dataset (in --out, default data/demo) unless a complete one is there;
    /// only --seed applies.
    #[arg(
        long,
        conflicts_with_all = ["objects", "train", "test", "pbr", "elevation", "azimuth", "distance", "camera",
            "make_objects"]
    )]
    demo: bool,
    /// Instead of a dataset, write the built-in objects (PLY + models_info.json) into this folder; the
    /// dataset's flags do not apply.
    #[arg(
        long,
        conflicts_with_all = ["out", "objects", "train", "test", "pbr", "elevation", "azimuth", "distance", "camera",
            "seed"]
    )]
    make_objects: Option<PathBuf>,
    /// Write into --out even when it is a non-empty folder that dprost synth did not make, removing first what
    /// synth writes there (train/, test/, train_pbr/, split/, models/, models_eval/, camera.json,
    /// test_targets_*.json; other files stay), so that the dataset does not contradict itself (its own earlier
    /// output is replaced so without --force); with --make-objects, replace files of the same names.
    #[arg(long)]
    force: bool,
}

/// Runs `dprost synth`.
pub fn run(args: SynthArgs) -> anyhow::Result<Outcome> {
    if let Some(dir) = args.make_objects {
        let objects = ObjectSet::builtin();
        refuse_existing(&objects.files(&dir), args.force)?;
        objects.write(&dir)?;
        println!("wrote {} objects to {}", objects.meshes.len(), dir.display());
        return Ok(Outcome::Done);
    }
    let dir = args.out.clone().unwrap_or_else(default_demo_dir);
    ctrlc_flag()?.set_exit_note(move || {
        format!(
            "the dataset in {} was cut off (dprost_synth.partial marks it): the same command (`{}`) makes it \
             anew",
            dir.display(),
            super::command_line()
        )
    });
    if args.demo {
        let dir = args.out.unwrap_or_else(default_demo_dir);
        let cfg = SynthConfig { seed: args.seed, ..SynthConfig::demo_default() };
        let start = std::time::Instant::now();
        ensure_demo_data(&dir, &cfg, "--out")?;
        println!("demo dataset ready in {} ({:.1} s)", dir.display(), start.elapsed().as_secs_f64());
        return Ok(Outcome::Done);
    }
    let out = args.out.ok_or_else(|| dprost::Error::config("--out", "is required"))?;
    let objects = match &args.objects {
        Some(dir) => ObjectSet::load(dir).with_context(|| format!("--objects {}", dir.display()))?,
        None => ObjectSet::builtin(),
    };
    let mut cfg = SynthConfig {
        train_per_object: args.train,
        test_per_object: args.test,
        pbr_images: args.pbr,
        elevation_deg: args.elevation,
        azimuth_deg: args.azimuth,
        seed: args.seed,
        ..SynthConfig::default()
    };
    if let Some(range) = args.distance {
        cfg = cfg.with_distance(range);
    }
    if let Some(file) = &args.camera {
        let camera = read_json(file).with_context(|| format!("--camera {}", file.display()))?;
        if let Some(fault) = camera_fault(&camera) {
            return Err(dprost::Error::malformed(file, None, fault))
                .with_context(|| format!("--camera {}", file.display()));
        }
        cfg = cfg.with_camera(&camera);
        cfg.validate().with_context(|| format!("--camera {}", file.display()))?;
    }
    if cfg.makes_no_image() {
        return Err(dprost::Error::config("--train, --test, --pbr", NO_IMAGE).into());
    }
    check_inputs(&objects, &cfg)?;
    let start = std::time::Instant::now();
    prepare_output(&out, args.force)?;
    let summary = generate(&out, &objects, &cfg)?;
    println!("wrote {} in {:.1} s", out.display(), start.elapsed().as_secs_f64());
    print!("{summary}");
    Ok(Outcome::Done)
}

/// Refuses, unless `force`, to replace the files of `files` that exist (`--make-objects`), naming them.
fn refuse_existing(files: &[PathBuf], force: bool) -> anyhow::Result<()> {
    let existing: Vec<String> =
        files.iter().filter(|f| f.exists()).map(|f| f.display().to_string()).collect();
    if force || existing.is_empty() {
        return Ok(());
    }
    Err(dprost::Error::config(
        "--make-objects",
        format!(
            "{} already {}: choose a new or empty folder, or pass --force to replace {}",
            existing.join(", "),
            if existing.len() == 1 { "exists" } else { "exist" },
            if existing.len() == 1 { "it" } else { "them" }
        ),
    )
    .into())
}

/// Parses a count of images up to `max`.
fn parse_count(s: &str, max: u32) -> Result<u32, String> {
    let n: u64 = s.trim().parse().map_err(|_| format!("{s:?} is not a count of images (0, 1, 2, …)"))?;
    u32::try_from(n).ok().filter(|&n| n <= max).ok_or_else(|| format!("{n} is above the bound {max}"))
}

/// Parses `--train`'s and `--test`'s images an object.
fn parse_per_object(s: &str) -> Result<u32, String> {
    parse_count(s, MAX_PER_OBJECT)
}

/// Parses `--pbr`'s images.
fn parse_pbr(s: &str) -> Result<u32, String> {
    parse_count(s, MAX_PBR_IMAGES)
}

/// Parses `MIN,MAX` and refuses it with `problem`'s words when they are not a range it takes.
fn parse_range(s: &str, problem: fn([f64; 2]) -> Option<&'static str>) -> Result<[f64; 2], String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    let [lo, hi] = parts.as_slice() else {
        return Err(format!("expected MIN,MAX, got {s:?}"));
    };
    let num = |v: &str| v.parse::<f64>().map_err(|_| format!("{v:?} is not a number"));
    let range = [num(lo)?, num(hi)?];
    problem(range).map_or(Ok(range), |p| Err(p.to_string()))
}

/// Parses `--elevation`'s `MIN,MAX`.
fn parse_elevation(s: &str) -> Result<[f64; 2], String> {
    parse_range(s, elevation_problem)
}

/// Parses `--azimuth`'s `MIN,MAX`.
fn parse_azimuth(s: &str) -> Result<[f64; 2], String> {
    parse_range(s, azimuth_problem)
}

/// Parses `--distance`'s `MIN,MAX`.
fn parse_distance(s: &str) -> Result<[f64; 2], String> {
    parse_range(s, distance_problem)
}
