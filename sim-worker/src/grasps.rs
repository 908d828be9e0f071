//! How a policy's grasps fare, for `sim-worker eval`: every step that lifts (dz > 0.5 of the
//! range) with the fingers closing while the holding flag was on is a lift attempt, kept when
//! the flag is still on after it, by the gripper's height at the grasp. And how many failed
//! episodes end with the fingers closed on nothing for their last ten steps (the policy
//! never re-opens). And the scripted top grasp that the grasp-tolerance grid (the
//! `grasp_tolerance` example) and its tests run: [`top_grasp_lifts`].
//!
//! ```
//! use sim_worker::grasps::GraspTally;
//! let mut t = GraspTally::default();
//! // Holding at 1.5 cm, then a closed lift that keeps it.
//! t.step(true, 0.015, -1.0, 1.0, true);
//! t.end_episode(true);
//! assert_eq!(t.lifts(), (1, 1));
//! ```

use std::fmt;

use schemas::{Action, Env};

use crate::{SimEnv, SimError};

/// Gripper heights at the grasp that the tally tells apart, metres (upper bounds).
const BANDS_M: [f32; 2] = [0.03, 0.05];
/// The last steps of a failed episode that count toward "closed on nothing".
const TAIL_STEPS: usize = 10;

/// Lift attempts and failed-episode endings over an evaluation.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GraspTally {
    /// Per height band (below 3 cm, 3–5 cm, above): (attempts, kept).
    bands: [(u32, u32); 3],
    failed: u32,
    closed_on_nothing: u32,
    /// This episode's (fingers closing, holding) per step.
    episode: Vec<(bool, bool)>,
}

impl GraspTally {
    /// One step: whether the flag was on before it, the gripper height then (metres), the
    /// action's p and dz, and whether the flag is on after it.
    pub fn step(&mut self, held_before: bool, z_before: f32, p: f32, dz: f32, held_after: bool) {
        if held_before && p < 0.0 && dz > 0.5 {
            let band = BANDS_M.iter().take_while(|&&b| z_before >= b).count();
            self.bands[band].0 += 1;
            self.bands[band].1 += u32::from(held_after);
        }
        self.episode.push((p < 0.0, held_after));
    }

    /// The episode is over.
    pub fn end_episode(&mut self, success: bool) {
        if !success {
            self.failed += 1;
            let tail = &self.episode[self.episode.len().saturating_sub(TAIL_STEPS)..];
            if tail.len() == TAIL_STEPS && tail.iter().all(|&(closing, held)| closing && !held) {
                self.closed_on_nothing += 1;
            }
        }
        self.episode.clear();
    }

    /// (attempts, kept) over every height.
    pub fn lifts(&self) -> (u32, u32) {
        self.bands
            .iter()
            .fold((0, 0), |(n, k), &(bn, bk)| (n + bn, k + bk))
    }
}

impl fmt::Display for GraspTally {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (n, k) = self.lifts();
        let [low, mid, high] = self.bands;
        write!(
            f,
            "lifts while holding: {k} of {n} kept (gripper below 3 cm {}/{}, 3-5 cm {}/{}, above {}/{}); \
             failed episodes closed on nothing for their last {TAIL_STEPS} steps: {} of {}",
            low.1, low.0, mid.1, mid.0, high.1, high.0, self.closed_on_nothing, self.failed
        )
    }
}

/// From the home pose (20 cm up), descends open to a Block Picking block's mid-height (3 × 5 cm
/// and 2.5 cm), closes, and lifts up to 4 × 5 cm: true once the task's success test holds.
pub fn top_grasp_lifts(env: &mut SimEnv) -> Result<bool, SimError> {
    let act = |p: f32, dz: f32| Action::from_array([p, 0.0, 0.0, dz, 0.0]);
    for dz in [-1.0, -1.0, -1.0, -0.5] {
        env.step(act(1.0, dz))?;
    }
    env.step(act(-1.0, 0.0))?;
    for _ in 0..4 {
        if env.step(act(-1.0, 1.0))?.success {
            return Ok(true);
        }
    }
    Ok(false)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lifts_are_counted_by_height_and_only_when_closing_upward_while_holding() {
        let mut t = GraspTally::default();
        t.step(true, 0.02, -0.9, 0.9, false); // low, lost
        t.step(true, 0.04, -0.9, 0.9, true); // mid, kept
        t.step(true, 0.06, -0.9, 0.9, true); // high, kept
        t.step(true, 0.06, 0.5, 0.9, false); // opening: not a lift
        t.step(false, 0.06, -0.9, 0.9, false); // not holding: not a lift
        t.step(true, 0.06, -0.9, 0.2, true); // barely up: not a lift
        assert_eq!(t.bands, [(1, 0), (1, 1), (1, 1)]);
        assert_eq!(t.lifts(), (3, 2));
    }

    #[test]
    fn a_failed_episode_ending_closed_and_empty_is_counted() {
        let mut t = GraspTally::default();
        for _ in 0..12 {
            t.step(false, 0.02, -1.0, 0.0, false);
        }
        t.end_episode(false);
        for _ in 0..12 {
            t.step(false, 0.02, 1.0, 0.0, false);
        }
        t.end_episode(false);
        for _ in 0..12 {
            t.step(false, 0.02, -1.0, 0.0, false);
        }
        t.end_episode(true);
        assert_eq!((t.closed_on_nothing, t.failed), (1, 2));
        assert!(t.to_string().contains("1 of 2"));
    }
}
