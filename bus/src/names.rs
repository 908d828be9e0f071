//! The one place that spells a run's service and node names.

/// The services of one run. Every process derives the names from the run name alone, so
/// there is exactly one place that spells them.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ServiceNames {
    /// Worker → learner (+ monitors): [`schemas::TransitionHeader`] + obs/next_obs slice.
    pub transitions: String,
    /// Learner → workers: [`schemas::WeightsHeader`] + parameter slice, history 1.
    pub weights: String,
    /// Worker → monitors: [`schemas::EpisodeStats`].
    pub episode_stats: String,
    /// Learner → monitors: [`schemas::LearnerStats`], history 1.
    pub learner_stats: String,
    /// Workers (and whoever finds a dead one) → monitors: [`schemas::WorkerStatus`].
    pub worker_status: String,
    /// Anyone → learner and workers: [`schemas::Control`].
    pub control: String,
    /// Learner → workers: [`schemas::Ack`], history 1.
    pub acks: String,
    /// Blackboard written by the learner: [`schemas::RateCounter`] and the learner's
    /// transitions subscriber id.
    pub counter: String,
    /// Prefix of the names of every node (process) of the run.
    pub node_prefix: String,
}

/// A run name that cannot be part of a service name.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("invalid run name '{0}': use 1-64 characters from letters, digits, '-', '_' and '.'")]
pub struct InvalidRunName(pub String);

impl ServiceNames {
    /// The service of a camera stream (`cameras[].stream` of `deploy/robot.toml`).
    pub fn camera(&self, stream: &str) -> String {
        format!("{}{stream}", self.node_prefix)
    }

    pub fn for_run(run: &str) -> Result<Self, InvalidRunName> {
        if !schemas::is_valid_run_name(run) {
            return Err(InvalidRunName(run.to_owned()));
        }
        let name = |service: &str| format!("equiloop/{run}/{service}");
        Ok(ServiceNames {
            transitions: name("transitions"),
            weights: name("weights"),
            episode_stats: name("stats/episodes"),
            learner_stats: name("stats/learner"),
            worker_status: name("stats/workers"),
            control: name("control"),
            acks: name("acks"),
            counter: name("counter"),
            node_prefix: name(""),
        })
    }
}

/// Who a process is on the bus; it names the process's node.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    /// The one learner of the run.
    Learner,
    /// Actor worker with this id (`0..schemas::MAX_WORKERS`).
    Worker(u32),
    /// A monitor (any number, each named by its pid).
    Monitor,
    /// Any other tool (benchmarks, probes, scripts), named by its pid.
    Tool(&'static str),
}

impl Role {
    /// The node name suffix after `equiloop/<run>/`.
    pub fn node_suffix(self) -> String {
        let pid = std::process::id();
        match self {
            Role::Learner => "learner".to_owned(),
            Role::Worker(id) => format!("worker-{id}"),
            Role::Monitor => format!("monitor-{pid}"),
            Role::Tool(name) => format!("{name}-{pid}"),
        }
    }

    /// The worker id a node name suffix stands for, if it is a worker's.
    pub fn worker_id_of(suffix: &str) -> Option<u32> {
        suffix.strip_prefix("worker-")?.parse().ok()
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
        assert_eq!(n.learner_stats, "equiloop/a/stats/learner");
        assert_eq!(n.node_prefix, "equiloop/a/");
    }

    #[test]
    fn run_names_that_would_escape_their_namespace_are_refused() {
        for bad in ["", "a/b", "a b", &"x".repeat(65)] {
            assert!(ServiceNames::for_run(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn worker_node_names_give_back_their_id() {
        assert_eq!(Role::worker_id_of(&Role::Worker(7).node_suffix()), Some(7));
        assert_eq!(Role::worker_id_of(&Role::Learner.node_suffix()), None);
    }
}
