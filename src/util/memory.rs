//! The machine's memory and byte counts in words, for estimates that refuse a size before allocating it.

use crate::error::{Error, Result};

/// The machine's total memory in bytes (`MemTotal` of `/proc/meminfo`), or `None` where it is unknown.
pub fn total_bytes() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// `bytes` in words: "512 B", "3.2 MB", "1.4 GB", "2.1 TB" (powers of 1000).
pub fn format_bytes(bytes: u64) -> String {
    let units = ["B", "kB", "MB", "GB", "TB", "PB", "EB"];
    let mut value = bytes as f64;
    let mut unit = 0;
    while value >= 1000.0 && unit + 1 < units.len() {
        value /= 1000.0;
        unit += 1;
    }
    if unit == 0 {
        format!("{bytes} B")
    } else {
        format!("{value:.1} {}", units[unit])
    }
}

/// Refuses work whose estimated memory `bytes` exceeds the machine's total memory; `key` names the config
/// keys or flags that set its size and `what` the work ("a training step").
pub fn check_fits(key: &str, what: &str, bytes: u64) -> Result<()> {
    check_fits_within(key, what, bytes, total_bytes(), "this machine")
}

/// Refuses work whose estimated memory `bytes` exceeds `total`, the memory of `place` (unknown: `None`).
pub fn check_fits_within(key: &str, what: &str, bytes: u64, total: Option<u64>, place: &str) -> Result<()> {
    match total {
        Some(total) if bytes > total => Err(Error::config(
            key,
            format!(
                "{what} needs about {} (estimated), more than the {} of memory of {place}",
                format_bytes(bytes),
                format_bytes(total)
            ),
        )),
        _ => Ok(()),
    }
}
