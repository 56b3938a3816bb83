//! The training data pipeline on the bop_tiny fixture (its `train` split as the real images, its `test`
//! split standing in for PBR): selection and hold-out, epoch plans, determinism across worker counts, box
//! noise statistics, crop geometry and the batch tensors.

use crate::support;

use dprost::config::{DataConfig, ImageList, SplitConfig};
use dprost::data::loader::Pool;
use dprost::data::{
    make_batch, noisy_box, plan_epoch, plan_validation, BatchTensors, Loader, Source, TrainingSet,
};
use dprost::geometry::crop::{crop_intrinsics, square_box};
use dprost::geometry::BBox;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::collections::HashSet;
use std::sync::Arc;

fn config() -> DataConfig {
    DataConfig {
        root: support::fixture("bop_tiny"),
        real: SplitConfig { split: "train".into(), ..SplitConfig::default() },
        pbr: SplitConfig { split: "test".into(), ..SplitConfig::default() },
        n_real: 3,
        n_pbr: 2,
        crop_size: 32,
        ..DataConfig::default()
    }
}

fn open(cfg: &DataConfig, fraction: f64) -> TrainingSet {
    TrainingSet::open(cfg, 5, fraction).expect("training set")
}

#[test]
fn selection_and_validation_hold_out() {
    let cfg = config();
    let set = open(&cfg, 0.25);
    assert_eq!(set.objects(), &[1, 2]);
    assert_eq!(set.train.len() + set.validation.len(), 24, "12 train images × 2 instances");
    assert_eq!(set.validation.len(), 6, "3 of 12 images held out, both instances of each");
    let val_images: HashSet<_> = set.validation.iter().map(|i| (i.scene_id, i.im_id)).collect();
    assert_eq!(val_images.len(), 3);
    assert!(set.train.iter().all(|i| !val_images.contains(&(i.scene_id, i.im_id))), "disjoint by image");
    assert_eq!(set.pbr.len(), 8);
    let again = open(&cfg, 0.25);
    assert_eq!(format!("{:?}", again.validation), format!("{:?}", set.validation), "seeded");
    let other = TrainingSet::open(&cfg, 6, 0.25).unwrap();
    let other_images: HashSet<_> = other.validation.iter().map(|i| (i.scene_id, i.im_id)).collect();
    assert_ne!(other_images, val_images, "another seed holds out other images");
    assert!((set.radius(1).unwrap() - set.dataset().radius(1).unwrap()).abs() < 1e-12);
}

#[test]
fn filters_objects_visibility_and_lists() {
    let mut cfg = config();
    cfg.objects = vec![1];
    let set = open(&cfg, 0.0);
    assert_eq!(set.train.len(), 12);
    assert!(set.train.iter().chain(&set.pbr).all(|i| i.obj_id == 1));
    assert_eq!(set.object_index(1).unwrap(), 0);
    assert!(set.object_index(2).is_err());
    cfg.objects = vec![2];
    cfg.min_visib_fract = 0.99;
    let e = support::error_of(TrainingSet::open(&cfg, 0, 0.0).unwrap_err(), "data");
    assert!(
        e.contains("no PBR instance of objects [2]"),
        "the block is partly hidden in every test image: {e}"
    );
    cfg.n_pbr = 0;
    let set = open(&cfg, 0.0);
    assert_eq!(set.train.len(), 10, "the block is partly cut off in 2 of 12 train images");
    assert!(set.pbr.is_empty());
    assert!(set.train.iter().all(|i| i.info.as_ref().unwrap().visib_fract >= 0.99));
    let dir = tempfile::tempdir().unwrap();
    let list = dir.path().join("list.txt");
    std::fs::write(&list, "000001/000003\n000001/000005\n").unwrap();
    let mut cfg = config();
    cfg.real.lists = vec![ImageList { file: list, scene: None }];
    let set = open(&cfg, 0.0);
    let ims: HashSet<u32> = set.train.iter().map(|i| i.im_id).collect();
    assert_eq!(ims, HashSet::from([2, 4]), "1-based frame numbers");
}

#[test]
fn missing_split_and_no_instances_are_clear_errors() {
    let mut cfg = config();
    cfg.pbr.split = "train_pbr".into();
    let e = support::error_of(TrainingSet::open(&cfg, 0, 0.0).unwrap_err(), "data");
    assert!(e.contains("split 'train_pbr' does not exist (splits here: [\"test\", \"train\"])"), "{e}");
    let dir = tempfile::tempdir().unwrap();
    let list = dir.path().join("list.txt");
    std::fs::write(&list, "000009/000001\n").unwrap();
    let mut cfg = config();
    cfg.real.lists = vec![ImageList { file: list, scene: None }];
    let e = support::error_of(TrainingSet::open(&cfg, 0, 0.0).unwrap_err(), "data");
    assert!(e.contains("list.txt, line 1") && e.contains("scene 9 image 0"), "{e}");
    cfg.real.allow_missing_frames = true;
    let e = support::error_of(TrainingSet::open(&cfg, 0, 0.0).unwrap_err(), "data");
    assert!(e.contains("no real training instance") && e.contains("image lists"), "{e}");
}

#[test]
fn a_missing_root_object_or_list_names_its_config_key() {
    let mut cfg = config();
    cfg.objects = vec![1, 7];
    let e = support::error_of(TrainingSet::open(&cfg, 0, 0.0).unwrap_err(), "data");
    assert!(e.contains("config key `data.objects`: objects [7] are not in") && e.contains("[1, 2]"), "{e}");
    let mut cfg = config();
    cfg.real.lists = vec![ImageList { file: "/no/such/list.txt".into(), scene: None }];
    let e = support::error_of(TrainingSet::open(&cfg, 0, 0.0).unwrap_err(), "io");
    assert!(e.contains("/no/such/list.txt: no such file (from config key `data.real.lists`)"), "{e}");
    let mut cfg = config();
    cfg.root = "/no/such/dataset".into();
    let e = support::error_of(TrainingSet::open(&cfg, 0, 0.0).unwrap_err(), "io");
    assert!(e.contains("/no/such/dataset") && e.contains("(from config key `data.root`)"), "{e}");
}

#[test]
fn epoch_plan_visits_every_instance_once_with_pbr_fill() {
    let cfg = config();
    let set = open(&cfg, 0.25);
    let plans = plan_epoch(&set, &cfg, 11, 0);
    assert_eq!(plans.len(), 18usize.div_ceil(3));
    let mut seen = Vec::new();
    for (b, p) in plans.iter().enumerate() {
        assert_eq!(p.index, b);
        let real: Vec<_> = p.jobs.iter().filter(|j| j.pool == Pool::Train).collect();
        let pbr: Vec<_> = p.jobs.iter().filter(|j| j.pool == Pool::Pbr).collect();
        assert_eq!((real.len(), pbr.len()), (3, 2));
        assert!(pbr.iter().all(|j| j.index < set.pbr.len()));
        seen.extend(real.iter().map(|j| j.index));
    }
    seen.sort_unstable();
    assert_eq!(seen, (0..18).collect::<Vec<_>>());
    assert_eq!(plan_epoch(&set, &cfg, 11, 0), plans, "same seed and epoch, same plan");
    let next = plan_epoch(&set, &cfg, 11, 1);
    assert_ne!(next[0].jobs, plans[0].jobs, "each epoch has its own order");
    let restored = plans[2].rng_after.restore().unwrap();
    assert_eq!(dprost::util::rng::RngState::capture(&restored), plans[2].rng_after);
}

#[test]
fn loader_is_deterministic_across_worker_counts() {
    let mut cfg = config();
    cfg.augment.enabled = true;
    let cfg = Arc::new(cfg);
    let set = Arc::new(open(&cfg, 0.25));
    let plans = plan_epoch(&set, &cfg, 3, 2);
    let run = |workers: usize, prefetch: usize| -> Vec<(Vec<f32>, Vec<f64>)> {
        Loader::new(set.clone(), cfg.clone(), 3, plans.clone(), true, workers, prefetch)
            .map(|b| b.expect("batch"))
            .flat_map(|b| b.samples)
            .map(|s| (s.crop, vec![s.bbox.x, s.bbox.y, s.bbox.w, s.bbox.h]))
            .collect()
    };
    let inline = run(0, 1);
    assert_eq!(inline.len(), 6 * 5);
    assert_eq!(run(1, 1), inline);
    assert_eq!(run(3, 2), inline);
    let direct = make_batch(&set, &cfg, 3, &plans[4], true).unwrap();
    assert_eq!(direct.samples[1].crop, inline[4 * 5 + 1].0, "a batch made alone equals the loader's");
    let mut other = Loader::new(set.clone(), cfg.clone(), 4, plans.clone(), true, 2, 1);
    let first = other.next_batch().unwrap().unwrap();
    assert_ne!(first.samples[0].bbox.x, inline[0].1[0], "another seed draws other box noise");
    drop(other);
}

#[test]
fn dropping_a_loader_early_stops_its_workers() {
    let cfg = Arc::new(config());
    let set = Arc::new(open(&cfg, 0.0));
    let plans = plan_epoch(&set, &cfg, 0, 0);
    let mut loader = Loader::new(set, cfg, 0, plans, true, 2, 1);
    assert!(loader.next_batch().unwrap().is_ok());
    drop(loader);
}

#[test]
fn box_noise_has_the_official_statistics() {
    let gt = BBox { x: 100.0, y: 50.0, w: 80.0, h: 40.0 };
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let n = 20_000;
    let mut d: Vec<Vec<f64>> = (0..4).map(|_| Vec::with_capacity(n)).collect();
    for _ in 0..n {
        let b = noisy_box(&gt, 0.1, &mut rng);
        d[0].push(b.x - gt.x);
        d[1].push(b.y - gt.y);
        d[2].push(b.x + b.w - gt.x - gt.w);
        d[3].push(b.y + b.h - gt.y - gt.h);
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let std = |v: &[f64]| {
        let m = mean(v);
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
    };
    for (k, expected) in [(0, 8.0), (1, 4.0), (2, 8.0), (3, 4.0)] {
        assert!(mean(&d[k]).abs() < 0.03 * expected * 4.0, "corner {k} mean {}", mean(&d[k]));
        let s = std(&d[k]);
        assert!((s - expected).abs() < 0.03 * expected, "corner {k} std {s}, expected {expected}");
    }
    let corr = {
        let (m0, m2) = (mean(&d[0]), mean(&d[2]));
        let cov = d[0].iter().zip(&d[2]).map(|(a, b)| (a - m0) * (b - m2)).sum::<f64>() / n as f64;
        cov / (std(&d[0]) * std(&d[2]))
    };
    assert!(corr.abs() < 0.03, "the two x corners are independent (correlation {corr})");
    let b = noisy_box(&gt, 0.0, &mut rng);
    assert_eq!(b, gt, "zero noise gives the GT box");
}

#[test]
fn samples_have_the_zoom_in_crop_geometry() {
    let mut cfg = config();
    cfg.box_noise = 0.0;
    let set = open(&cfg, 0.0);
    let plans = plan_epoch(&set, &cfg, 1, 0);
    let batch = make_batch(&set, &cfg, 1, &plans[0], true).unwrap();
    for s in &batch.samples {
        assert_eq!(s.crop.len(), 3 * 32 * 32);
        assert!(s.crop.iter().all(|v| (0.0..=1.0).contains(v)));
        let list = if s.source == Source::Real { &set.train } else { &set.pbr };
        let inst =
            list.iter().find(|i| (i.scene_id, i.im_id, i.gt_id) == (s.scene_id, s.im_id, s.gt_id)).unwrap();
        let gt = BBox::from_xywh(inst.info.as_ref().unwrap().bbox_obj);
        assert_eq!(s.bbox, gt);
        let square = square_box(&gt, 1.1);
        assert_eq!(s.square, square);
        assert!((s.square.w - 1.1 * gt.w.max(gt.h)).abs() < 1e-9);
        assert_eq!(s.k_crop, crop_intrinsics(&s.k_full, &square, 32));
        let p = s.pose_radius_units();
        assert!((p.t * s.radius - s.pose.t).norm() < 1e-9);
        // The object's origin projects inside the crop, near its centre (bbox_obj surrounds the object).
        let c = s.k_crop.project(&s.pose.t);
        assert!(c.x > 4.0 && c.x < 28.0 && c.y > 4.0 && c.y < 28.0, "centre at {c:?}");
    }
    let t = BatchTensors::new(&batch.samples, None, &candle_core::Device::Cpu).unwrap();
    assert_eq!(t.input.crop.dims(), &[5, 3, 32, 32]);
    assert_eq!(t.input.k_crop.dims(), &[5, 3, 3]);
    assert_eq!(t.input.bbox.dims(), &[5, 4]);
    assert_eq!(t.target.r.dims(), &[5, 3, 3]);
    assert_eq!(t.target.t.dims(), &[5, 3]);
    let idx: Vec<u32> = t.input.obj_index.to_vec1().unwrap();
    assert_eq!(idx, batch.samples.iter().map(|s| s.obj_index as u32).collect::<Vec<_>>());
    let t0: Vec<Vec<f32>> = t.target.t.to_vec2().unwrap();
    let s0 = batch.samples[0].pose_radius_units().t;
    assert!((t0[0][2] as f64 - s0.z).abs() < 1e-5);
}

#[test]
fn validation_batches_cover_the_held_out_part_with_fixed_boxes() {
    let cfg = config();
    let set = open(&cfg, 0.25);
    let plans = plan_validation(&set, 4, 8);
    assert_eq!(plans.len(), 2);
    assert_eq!(plans.iter().map(|p| p.jobs.len()).sum::<usize>(), set.validation.len());
    let a = make_batch(&set, &cfg, 8, &plans[0], false).unwrap();
    let b = make_batch(&set, &cfg, 8, &plans[0], false).unwrap();
    assert_eq!(a.samples, b.samples);
    assert!(a.samples.iter().all(|s| s.source == Source::Real));
}
