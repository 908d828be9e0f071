//! # monitor
//!
//! Owns the `monitor` binary: it attaches to a running bus, shows live status, writes metrics
//! as JSONL and renders PNG plots.
//!
//! Must not know: anything it does not read from the bus or from metrics files.

/// The success rate over the most recent `window` episodes (1.0 = all succeeded), or `None`
/// before the first episode.
pub fn recent_success_rate(successes: &[bool], window: usize) -> Option<f64> {
    let recent = &successes[successes.len().saturating_sub(window)..];
    if recent.is_empty() {
        return None;
    }
    Some(recent.iter().filter(|s| **s).count() as f64 / recent.len() as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn success_rate_uses_only_the_window() {
        assert_eq!(recent_success_rate(&[], 100), None);
        let s = [false, false, true, true];
        assert_eq!(recent_success_rate(&s, 2), Some(1.0));
        assert_eq!(recent_success_rate(&s, 100), Some(0.5));
    }
}
