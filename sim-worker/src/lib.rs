//! # sim-worker
//!
//! Owns the rapier3d scenes of the four tasks, the parallel-jaw gripper, the height-map
//! renderer, the expert planners and the `sim-worker` binary.
//!
//! Must not know: the learner's internals.

/// The reference workspace (spec §4.1): x ∈ [0.30, 0.60], y ∈ [−0.15, 0.15], z ∈ [0.01, 0.25],
/// metres, world frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Workspace {
    pub min: [f32; 3],
    pub max: [f32; 3],
}

impl Default for Workspace {
    fn default() -> Self {
        Workspace {
            min: [0.30, -0.15, 0.01],
            max: [0.60, 0.15, 0.25],
        }
    }
}

impl Workspace {
    /// The nearest point of the box: where a target outside it is sent.
    pub fn clip(&self, p: [f32; 3]) -> [f32; 3] {
        std::array::from_fn(|i| p[i].clamp(self.min[i], self.max[i]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn targets_outside_the_workspace_are_clipped_to_its_faces() {
        let w = Workspace::default();
        assert_eq!(w.clip([0.45, 0.0, 0.2]), [0.45, 0.0, 0.2]);
        assert_eq!(w.clip([0.9, -0.3, -1.0]), [0.60, -0.15, 0.01]);
    }
}
