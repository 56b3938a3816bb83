//! Recalls, the VOCap area under the accuracy–threshold curve, and COCO's average precision.

/// The percentage (0–100) of `errors` strictly below `threshold`; NaN and ∞ (missing) count as failures.
/// An empty list gives 0.
pub fn recall(errors: &[f64], threshold: f64) -> f64 {
    if errors.is_empty() {
        return 0.0;
    }
    100.0 * errors.iter().filter(|&&e| e < threshold).count() as f64 / errors.len() as f64
}

/// The VOCap AUC (YCB-Video toolbox) of `errors` in metres up to `max` (0.1 m), as a fraction in [0, 1].
///
/// Errors above `max`, NaN and ∞ (missing estimates) are infinite. The sorted errors get accuracies k/n, with
/// n counting every instance; the finite ones d_1 ≤ … ≤ d_m form the points [0, d_1 … d_m, max] with
/// accuracies [0, a_1 … a_m, a_m], and the AUC is Σ (x_i − x_{i−1})·a_i / max over the steps with
/// x_i ≠ x_{i−1} — a right-endpoint rule, not the exact area. No finite error gives 0.
pub fn vocap_auc(errors: &[f64], max: f64) -> f64 {
    let n = errors.len();
    let mut finite: Vec<f64> = errors.iter().copied().filter(|e| e.is_finite() && *e <= max).collect();
    if finite.is_empty() {
        return 0.0;
    }
    finite.sort_by(f64::total_cmp);
    let m = finite.len();
    let mut x = Vec::with_capacity(m + 2);
    let mut a = Vec::with_capacity(m + 2);
    x.push(0.0);
    a.push(0.0);
    for (k, d) in finite.iter().enumerate() {
        x.push(*d);
        a.push((k + 1) as f64 / n as f64);
    }
    x.push(max);
    a.push(m as f64 / n as f64);
    let mut sum = 0.0;
    for i in 1..x.len() {
        if x[i] != x[i - 1] {
            sum += (x[i] - x[i - 1]) * a[i];
        }
    }
    sum / max
}

/// The average precision of a ranking, as a fraction in [0, 1], by COCO's 101-point rule as the BOP toolkit's
/// `calc_ap` computes it: `ranked` says, best score first, whether each detection is a true positive, and
/// `positives` is the number of instances to find.
///
/// At each recall r = 0, 0.01, …, 1 the precision is the largest at a recall ≥ r, the points (0, 0) and
/// (1, 0) included; the AP is their mean. No instance to find gives 0.
pub fn average_precision(ranked: &[bool], positives: usize) -> f64 {
    if positives == 0 {
        return 0.0;
    }
    let mut recalls = Vec::with_capacity(ranked.len() + 2);
    let mut precisions = Vec::with_capacity(ranked.len() + 2);
    recalls.push(0.0);
    precisions.push(0.0);
    let mut tp = 0usize;
    for (i, &hit) in ranked.iter().enumerate() {
        tp += hit as usize;
        recalls.push(tp as f64 / positives as f64);
        precisions.push(tp as f64 / (i + 1) as f64);
    }
    recalls.push(1.0);
    precisions.push(0.0);
    // The recalls never decrease along the ranking, so those ≥ r form a suffix: take its largest precision.
    let mut best_after = precisions.clone();
    for i in (0..best_after.len() - 1).rev() {
        best_after[i] = best_after[i].max(best_after[i + 1]);
    }
    let sum: f64 = (0..=100)
        .map(|i| {
            let r = if i == 100 { 1.0 } else { i as f64 * 0.01 };
            best_after[recalls.partition_point(|&x| x < r)]
        })
        .sum();
    sum / 101.0
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn average_precision_follows_the_bop_toolkit() {
        // The toolkit's calc_ap on the same rankings (its own example first).
        assert!(close(average_precision(&[false, true, true, false, true, false], 6), 0.32541254125412544));
        assert!(close(average_precision(&[true, true, false, true], 3), 0.9158415841584159));
        assert!(close(average_precision(&[true, false, true], 5), 0.3399339933993399));
        assert_eq!(average_precision(&[true], 1), 1.0);
        assert_eq!(average_precision(&[false, false], 2), 0.0);
        assert_eq!(average_precision(&[], 2), 0.0);
        assert_eq!(average_precision(&[true], 0), 0.0);
    }

    #[test]
    fn recall_is_strict_and_counts_missing_as_failures() {
        assert_eq!(recall(&[1.0, 2.0, f64::INFINITY, f64::NAN], 2.0), 25.0);
        assert_eq!(recall(&[1.0, 1.5], 2.0), 100.0);
        assert_eq!(recall(&[], 2.0), 0.0);
    }

    #[test]
    fn all_missing_or_above_max_gives_zero() {
        assert_eq!(vocap_auc(&[f64::INFINITY, f64::INFINITY], 0.1), 0.0);
        assert_eq!(vocap_auc(&[0.2, 0.11], 0.1), 0.0);
        assert_eq!(vocap_auc(&[], 0.1), 0.0);
    }

    #[test]
    fn one_error_gives_one_whatever_its_value() {
        // Points [0, d, 0.1] with accuracies [0, 1, 1]: the right-endpoint rule credits [0, d] fully.
        assert!(close(vocap_auc(&[0.05], 0.1), 1.0));
        assert!(close(vocap_auc(&[0.0999], 0.1), 1.0));
        // An error exactly at the maximum stays finite and adds a zero-width step.
        assert!(close(vocap_auc(&[0.1], 0.1), 1.0));
    }

    #[test]
    fn values_above_max_and_missing_lower_the_accuracy() {
        // d = [0.05] of n = 2: 10·(0.05·0.5 + 0.05·0.5).
        assert!(close(vocap_auc(&[0.2, 0.05], 0.1), 0.5));
        assert!(close(vocap_auc(&[f64::INFINITY, 0.05], 0.1), 0.5));
    }

    #[test]
    fn ties_take_the_accuracy_of_the_first_tied_point() {
        // n = 4, d = [0.02, 0.02, 0.06], a = [.25, .5, .75]: steps 0.02·.25 (the tie's zero step is
        // skipped), 0.04·.75, 0.04·.75 → 10·0.065.
        assert!(close(vocap_auc(&[0.06, 0.02, f64::INFINITY, 0.02], 0.1), 0.65));
        // Without the tie: 0.01·.25 + 0.01·.5 + 0.04·.75 + 0.04·.75.
        assert!(close(vocap_auc(&[0.06, 0.01, f64::INFINITY, 0.02], 0.1), 0.675));
    }
}
