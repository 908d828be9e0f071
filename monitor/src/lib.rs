//! # monitor
//!
//! Owns the `monitor` binary: it attaches to a running bus at any time ([`live::attach`]),
//! shows a live status line, writes the metrics as JSONL ([`metrics`]) and renders PNG
//! plots with plotters ([`plot`]); `monitor plot <metrics.jsonl>...` renders the same
//! figures offline, with mean ± standard error over runs when given several files;
//! `monitor eval-curve <run>...` draws greedy success against env steps from the evaluated
//! actor snapshots ([`evals`]); `monitor summary <run>...` prints finished runs' results as
//! a Markdown table ([`summary`]); [`comparison`] draws the paper-style comparison figure the
//! `experiment` binary writes; `monitor --run R control <command>` sends the run a
//! command ([`control`]).
//!
//! It never slows the run: it only subscribes, every service it reads overwrites (or, for
//! transitions, skips it) when it lags, and it publishes nothing but the commands it is told
//! to send.
//!
//! Must not know: anything it does not read from the bus or from metrics files.
//!
//! ```
//! use monitor::plot::curve;
//! // Two runs, two env-step bins: the mean over runs and its standard error per bin.
//! let c = curve(&[vec![(10, 0.0), (20, 1.0)], vec![(10, 1.0), (20, 1.0)]], 2);
//! assert_eq!(c.mean, vec![0.5, 1.0]);
//! assert_eq!(c.se[0], Some(0.5));
//! ```

pub mod comparison;
pub mod control;
pub mod evals;
pub mod live;
pub mod metrics;
pub mod plot;
pub mod state;
pub mod summary;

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
