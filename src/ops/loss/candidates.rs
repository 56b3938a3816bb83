//! The host side of GM's CUDA op, apart from the launches: which sample owns each GT candidate, how many
//! candidates' per-ray terms one pass makes, and each sample's nearest candidate. Public and built without
//! the `cuda` feature, so that the tests that run the kernels on the host follow the CUDA op's own plan.

use candle_core::WithDType;

/// Per-ray and per-row terms of the loss: Σ‖e‖, U (3), N₁ (9), N₂ (9).
pub const TERMS: usize = 22;

/// Numbers per candidate in the result: GM, ∂GM/∂R (9), ∂GM/∂t (3).
pub const PACKED: usize = 13;

/// The most device memory the per-ray terms of one pass take (bytes): 93 candidates of 128² rays.
pub const TERMS_BUDGET: usize = 256 << 20;

/// The sample of each candidate, in order: sample i owns the next `counts[i]` candidates.
pub fn owners(counts: &[usize]) -> Vec<u32> {
    counts.iter().enumerate().flat_map(|(i, &k)| std::iter::repeat_n(i as u32, k)).collect()
}

/// How many of `candidates` candidates of `rays` rays each one pass takes, the f64 terms of a pass staying
/// within `budget` bytes (at least one candidate a pass; no more than there are).
pub fn pass_len(candidates: usize, rays: usize, budget: usize) -> usize {
    (budget / (rays * TERMS * std::mem::size_of::<f64>()).max(1)).clamp(1, candidates.max(1))
}

/// Of packed rows `[C·13]` (GM first), each sample's row with the smallest GM among its `counts[i]`
/// candidates, the first on ties: `[B·13]`.
pub fn nearest_rows<T: WithDType>(all: &[T], counts: &[usize]) -> Vec<T> {
    let mut out = Vec::with_capacity(counts.len() * PACKED);
    let mut start = 0;
    for &k in counts {
        let rows = &all[start * PACKED..(start + k) * PACKED];
        let gm = |c: usize| rows[c * PACKED].to_f64();
        let best = (0..k).fold(0, |best, c| if gm(c) < gm(best) { c } else { best });
        out.extend_from_slice(&rows[best * PACKED..(best + 1) * PACKED]);
        start += k;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn owners_follow_the_counts() {
        assert_eq!(owners(&[1, 3, 0, 2]), vec![0, 1, 1, 1, 3, 3]);
        assert!(owners(&[]).is_empty());
    }

    #[test]
    fn a_pass_fills_the_budget_and_no_more() {
        let one = 128 * 128 * TERMS * 8;
        assert_eq!(pass_len(360, 128 * 128, TERMS_BUDGET), 93);
        assert_eq!(pass_len(360, 128 * 128, 3 * one), 3);
        assert_eq!(pass_len(360, 128 * 128, 3 * one - 1), 2);
        assert_eq!(pass_len(14, 128 * 128, TERMS_BUDGET), 14);
        assert_eq!(pass_len(360, 128 * 128, one / 2), 1);
        assert_eq!(pass_len(0, 0, TERMS_BUDGET), 1);
    }

    #[test]
    fn each_sample_keeps_its_smallest_gm_first_on_ties() {
        let row = |gm: f64, tag: f64| [gm, tag, tag, tag, tag, tag, tag, tag, tag, tag, tag, tag, tag];
        let all: Vec<f64> =
            [row(0.5, 0.0), row(0.3, 1.0), row(0.2, 2.0), row(0.2, 3.0), row(0.9, 4.0)].concat();
        let best = nearest_rows(&all, &[1, 3, 1]);
        assert_eq!(best.len(), 3 * PACKED);
        assert_eq!(best.chunks_exact(PACKED).map(|r| r[1]).collect::<Vec<_>>(), vec![0.0, 2.0, 4.0]);
        assert_eq!(best[PACKED], 0.2);
    }
}
