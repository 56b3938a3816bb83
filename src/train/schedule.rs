//! The step learning-rate schedule: the base rate, multiplied by a factor at the start of given epochs.

use crate::config::OptimConfig;

/// A piecewise-constant learning rate over epochs.
#[derive(Debug, Clone, PartialEq)]
pub struct StepSchedule {
    base: f64,
    drops: Vec<usize>,
    factor: f64,
}

impl StepSchedule {
    /// A schedule starting at `base` and multiplied by `factor` at the start of each epoch in `drops`.
    pub fn new(base: f64, drops: Vec<usize>, factor: f64) -> Self {
        StepSchedule { base, drops, factor }
    }

    /// The schedule a config asks for (paper: 1e-4, ÷10 at epoch 2000 of 3000).
    pub fn from_config(o: &OptimConfig) -> Self {
        Self::new(o.lr, o.lr_drops.clone(), o.lr_factor)
    }

    /// The learning rate during 0-based `epoch`.
    pub fn lr_at(&self, epoch: usize) -> f64 {
        let n = self.drops.iter().filter(|&&d| d <= epoch).count();
        self.base * self.factor.powi(n as i32)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_schedule_drops_at_2000() {
        let s = StepSchedule::new(1e-4, vec![2000], 0.1);
        assert_eq!(s.lr_at(0), 1e-4);
        assert_eq!(s.lr_at(1999), 1e-4);
        assert!((s.lr_at(2000) - 1e-5).abs() < 1e-20);
        assert!((s.lr_at(2999) - 1e-5).abs() < 1e-20);
    }

    #[test]
    fn several_drops_compound() {
        let s = StepSchedule::new(1.0, vec![2, 4], 0.5);
        let lrs: Vec<f64> = (0..6).map(|e| s.lr_at(e)).collect();
        assert_eq!(lrs, vec![1.0, 1.0, 0.5, 0.5, 0.25, 0.25]);
    }
}
