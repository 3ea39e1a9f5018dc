//! The process's memory as the OS reports it, for the per-iteration stats (Linux only; `None`
//! elsewhere or when `/proc` cannot be read).

/// Current resident set size in MiB (`VmRSS`).
pub fn resident_mib() -> Option<f64> {
    status_kib("VmRSS:").map(|k| k as f64 / 1024.0)
}

/// Peak resident set size of the process so far in MiB (`VmHWM`).
pub fn peak_resident_mib() -> Option<f64> {
    status_kib("VmHWM:").map(|k| k as f64 / 1024.0)
}

fn status_kib(key: &str) -> Option<u64> {
    let text = std::fs::read_to_string("/proc/self/status").ok()?;
    parse_kib(&text, key)
}

/// The value in kB of the `key` line of a `/proc/<pid>/status` text.
fn parse_kib(text: &str, key: &str) -> Option<u64> {
    let line = text.lines().find(|l| l.starts_with(key))?;
    line[key.len()..].trim().strip_suffix("kB")?.trim().parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_status_lines() {
        let text = "Name:\tx\nVmHWM:\t  20480 kB\nVmRSS:\t   1024 kB\n";
        assert_eq!(parse_kib(text, "VmRSS:"), Some(1024));
        assert_eq!(parse_kib(text, "VmHWM:"), Some(20480));
        assert_eq!(parse_kib(text, "VmSwap:"), None);
        assert_eq!(parse_kib("VmRSS: lots", "VmRSS:"), None);
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn reads_this_process() {
        let (now, peak) = (resident_mib().unwrap(), peak_resident_mib().unwrap());
        assert!(now > 0.0 && peak >= now, "{now} {peak}");
    }
}
