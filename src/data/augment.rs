//! Photometric augmentation of a crop (off by default, as in the paper): brightness, contrast, saturation and
//! additive Gaussian noise, in that order, clamped to [0, 1].

use crate::config::AugmentConfig;
use rand::Rng;
use rand_distr::StandardNormal;

/// Augments a planar [3, size, size] crop in place. Each factor is drawn uniformly from [1 − a, 1 + a] with
/// `a` the config's amplitude; contrast scales about the crop's mean grey, saturation about each pixel's
/// grey (ITU-R 601 luma weights); a zero amplitude leaves its step out.
pub fn augment<R: Rng>(crop: &mut [f32], size: usize, cfg: &AugmentConfig, rng: &mut R) {
    let n = size * size;
    let mut factor = |a: f64| if a > 0.0 { rng.random_range(1.0 - a..=1.0 + a) as f32 } else { 1.0 };
    let brightness = factor(cfg.brightness);
    let contrast = factor(cfg.contrast);
    let saturation = factor(cfg.saturation);
    let grey = |c: &[f32], i: usize| 0.299 * c[i] + 0.587 * c[n + i] + 0.114 * c[2 * n + i];
    if cfg.brightness > 0.0 {
        crop.iter_mut().for_each(|v| *v *= brightness);
    }
    if cfg.contrast > 0.0 {
        let mean = (0..n).map(|i| grey(crop, i)).sum::<f32>() / n as f32;
        crop.iter_mut().for_each(|v| *v = (*v - mean) * contrast + mean);
    }
    if cfg.saturation > 0.0 {
        for i in 0..n {
            let g = grey(crop, i);
            for c in 0..3 {
                let v = &mut crop[c * n + i];
                *v = g + (*v - g) * saturation;
            }
        }
    }
    let std = cfg.noise as f32;
    for v in crop.iter_mut() {
        if std > 0.0 {
            *v += std * rng.sample::<f32, _>(StandardNormal);
        }
        *v = v.clamp(0.0, 1.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn cfg(b: f64, c: f64, s: f64, n: f64) -> AugmentConfig {
        AugmentConfig { enabled: true, brightness: b, contrast: c, saturation: s, noise: n }
    }

    #[test]
    fn zero_amplitudes_are_the_identity() {
        let mut crop: Vec<f32> = (0..3 * 16).map(|i| i as f32 / 48.0).collect();
        let before = crop.clone();
        augment(&mut crop, 4, &cfg(0.0, 0.0, 0.0, 0.0), &mut ChaCha8Rng::seed_from_u64(1));
        assert_eq!(crop, before);
    }

    #[test]
    fn grey_pixels_keep_grey_under_saturation_and_values_stay_in_range() {
        let mut crop = vec![0.5f32; 3 * 64];
        augment(&mut crop, 8, &cfg(0.0, 0.0, 0.9, 0.0), &mut ChaCha8Rng::seed_from_u64(2));
        assert!(crop.iter().all(|&v| (v - 0.5).abs() < 1e-6), "grey has no saturation to change");
        let mut crop: Vec<f32> = (0..3 * 64).map(|i| (i % 7) as f32 / 6.0).collect();
        augment(&mut crop, 8, &cfg(0.5, 0.5, 0.5, 0.3), &mut ChaCha8Rng::seed_from_u64(3));
        assert!(crop.iter().all(|&v| (0.0..=1.0).contains(&v)));
    }

    #[test]
    fn brightness_scales_uniformly() {
        let mut crop = vec![0.25f32; 3 * 4];
        augment(&mut crop, 2, &cfg(0.5, 0.0, 0.0, 0.0), &mut ChaCha8Rng::seed_from_u64(4));
        let f = crop[0] / 0.25;
        assert!((0.5..=1.5).contains(&f) && (f - 1.0).abs() > 1e-4);
        assert!(crop.iter().all(|&v| (v - crop[0]).abs() < 1e-7));
    }
}
