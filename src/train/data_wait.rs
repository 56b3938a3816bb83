//! The hint a training run gives when its steps wait for data: which key to raise, and how far the machine
//! allows.

/// A share of the training time spent waiting for batches above which a run says so.
pub const DATA_WAIT_HINT: f64 = 0.25;

/// What to do when the steps waited for data `share` (0 to 1) of the time with `workers` loader threads
/// on this machine; `None` at or below [`DATA_WAIT_HINT`].
pub fn data_wait_hint(share: f64, workers: usize) -> Option<String> {
    hint(share, workers, std::thread::available_parallelism().map_or(1, |n| n.get()))
}

/// [`data_wait_hint`] on a machine of `cores` cores.
fn hint(share: f64, workers: usize, cores: usize) -> Option<String> {
    if share.is_nan() || share <= DATA_WAIT_HINT {
        return None;
    }
    let pct = 100.0 * share;
    let more = format!("--set run.workers=N; this machine has {cores} cores");
    Some(if workers == 0 {
        format!(
            "the steps waited for data {pct:.0} % of the time: with run.workers = 0 every batch is made on the \
             training thread; workers make them ahead, in parallel ({more})"
        )
    } else {
        format!(
            "the steps waited for data {pct:.0} % of the time: {workers} loader worker{} do not keep up; more \
             keep batches ready ({more}), and a larger run.prefetch evens out slow batches",
            if workers == 1 { "" } else { "s" }
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_hint_names_the_key_the_share_and_the_cores() {
        assert_eq!(hint(0.25, 2, 16), None);
        assert_eq!(hint(f64::NAN, 2, 16), None);
        let two = hint(0.4, 2, 16).expect("a hint");
        assert!(two.contains("40 %") && two.contains("2 loader workers do not keep up"), "{two}");
        assert!(two.contains("--set run.workers=N; this machine has 16 cores"), "{two}");
        let none = hint(0.9, 0, 4).expect("a hint");
        assert!(none.contains("90 %") && none.contains("run.workers = 0"), "{none}");
    }
}
