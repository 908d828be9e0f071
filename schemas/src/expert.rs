//! What the simulator's and the robot's scripted experts share (docs/REFERENCE.md §4.4): the
//! step rule that moves toward a waypoint within one action's range, and Block Pushing's push
//! geometry. Each side plans its waypoints from what it can see (object poses in the sim, the
//! cameras on the robot) and turns them into actions here.
//!
//! ```
//! use schemas::expert::step_toward;
//! // 12 cm away along x: a full 5 cm step, not there yet, the fingers as on the way.
//! let (a, lands) = step_toward([0.12, 0.0, -0.01], 0.1, 1.0, 0.0);
//! assert_eq!((a.dx_m, a.dz_m, a.open_ratio, lands), (0.05, -0.01, 1.0, false));
//! // Within one step: it lands, with the arrival opening.
//! let (a, lands) = step_toward([0.03, 0.0, 0.0], 0.1, 1.0, 0.0);
//! assert_eq!((a.dx_m, a.open_ratio, lands), (0.03, 0.0, true));
//! ```

use crate::env::PhysicalAction;

/// Block Pushing: how far behind the block the push starts, metres (the reference's 0.08).
pub const PRE_PUSH_M: f32 = 0.08;
/// Block Pushing: the push ends this far short of the goal, metres (the reference's 0.035).
pub const PUSH_SHORT_M: f32 = 0.035;

/// One expert step toward a waypoint `d` = (x, y, z) metres and `dyaw` radians away: each
/// entry clipped to one action's range ([`PhysicalAction::DPOS_M`], [`PhysicalAction::DROT_RAD`]),
/// the fingers at `moving` on the way and at `arrive` on the step that lands. It lands when
/// every |Δ| is within one step. Returns the step and whether it lands.
pub fn step_toward(d: [f32; 3], dyaw: f32, moving: f32, arrive: f32) -> (PhysicalAction, bool) {
    let (dpos, drot) = (PhysicalAction::DPOS_M, PhysicalAction::DROT_RAD);
    let lands = d.iter().all(|v| v.abs() <= dpos) && dyaw.abs() <= drot;
    let c = |v: f32| v.clamp(-dpos, dpos);
    let step = PhysicalAction {
        open_ratio: if lands { arrive } else { moving },
        dx_m: c(d[0]),
        dy_m: c(d[1]),
        dz_m: c(d[2]),
        dtheta_rad: dyaw.clamp(-drot, drot),
    };
    (step, lands)
}
