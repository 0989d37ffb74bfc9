//! This process's resource use from `/proc/self` (Linux): CPU seconds and memory, for benchmarks.
//! Elsewhere the readers return NaN / None rather than failing.

/// Process CPU seconds (user + system, all threads) from /proc/self/stat (clock ticks at 100 Hz).
/// Wall time on a shared machine depends on the other load; CPU time is the steadier of the two.
pub fn cpu_secs() -> f64 {
    std::fs::read_to_string("/proc/self/stat")
        .ok()
        .and_then(|s| {
            // Fields after the parenthesised command name; utime and stime are the 12th and 13th.
            let rest = &s[s.rfind(')')? + 2..];
            let f: Vec<&str> = rest.split_whitespace().collect();
            Some((f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?) / 100.0)
        })
        .unwrap_or(f64::NAN)
}

/// A `/proc/self/status` memory field in MiB: `"VmHWM:"` (peak resident set), `"VmRSS:"` (current).
pub fn mem_mib(key: &str) -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let kib: f64 = s.lines().find(|l| l.starts_with(key))?.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

/// Peak resident set size of this process so far, MiB.
pub fn peak_rss_mib() -> Option<f64> {
    mem_mib("VmHWM:")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// While 64 MiB are held and touched, the resident set is at least that large (in MiB: a KiB /
    /// MiB mix-up would read ~65,536 or ~0.06), and the peak is never below the current resident set. Linux only, as the project is.
    #[test]
    fn peak_rss_follows_an_allocation() {
        let v = vec![1u8; 64 << 20];
        std::hint::black_box(&v);
        let rss = mem_mib("VmRSS:").unwrap();
        assert!((60.0..60_000.0).contains(&rss), "VmRSS {rss} MiB with 64 MiB held");
        assert!(peak_rss_mib().unwrap() >= rss);
        assert!(cpu_secs() >= 0.0);
        drop(v);
    }
}
