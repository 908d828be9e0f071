//! # bus
//!
//! Owns the shared-memory bus of a run over iceoryx2: the names of a run's services, typed
//! publishers and subscribers, liveness of the processes on it, and the rate-limit counter.
//!
//! Must not know: networks, physics, robot protocols.
//!
//! ```
//! let names = bus::ServiceNames::for_run("run7").unwrap();
//! assert_eq!(names.weights, "equiloop/run7/weights");
//! ```

/// The services of one run. Every process derives the names from the run name alone, so
/// there is exactly one place that spells them.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ServiceNames {
    pub transitions: String,
    pub weights: String,
    pub stats: String,
    pub control: String,
    pub acks: String,
}

/// A run name that cannot be part of a service name.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("invalid run name '{0}': use 1-64 characters from letters, digits, '-', '_' and '.'")]
pub struct InvalidRunName(pub String);

impl ServiceNames {
    pub fn for_run(run: &str) -> Result<Self, InvalidRunName> {
        let ok = (1..=64).contains(&run.len())
            && run
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'));
        if !ok {
            return Err(InvalidRunName(run.to_owned()));
        }
        let name = |service: &str| format!("equiloop/{run}/{service}");
        Ok(ServiceNames {
            transitions: name("transitions"),
            weights: name("weights"),
            stats: name("stats"),
            control: name("control"),
            acks: name("acks"),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_namespaced_by_run() {
        let n = ServiceNames::for_run("a").unwrap();
        assert_eq!(n.transitions, "equiloop/a/transitions");
        assert_eq!(n.acks, "equiloop/a/acks");
    }

    #[test]
    fn run_names_that_would_escape_their_namespace_are_refused() {
        for bad in ["", "a/b", "a b", &"x".repeat(65)] {
            assert!(ServiceNames::for_run(bad).is_err(), "{bad:?}");
        }
    }
}
