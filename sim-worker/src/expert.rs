//! The scripted experts (docs/REFERENCE.md §4.4): each moves toward waypoints with steps clipped to
//! the action ranges and sends its gripper command on the step that arrives.
//!
//! They read the objects' true poses at every step and re-aim at them, so each keeps only its
//! task's [`Progress`] (which phase, which waypoint), where the robot's experts plan a list of
//! waypoints from one camera look and follow it (`robot_worker::task::expert::Plan`). Both
//! step with the shared rule, `schemas::expert::step_toward`.
//!
//! One deliberate change: the picking and bowl experts align the gripper with the block's
//! nearest face pair (the block's yaw reduced by its 90° symmetry toward the current yaw), where
//! the reference turns to the raw Euler yaw; this only shortens the turn.

use std::f32::consts::{FRAC_PI_2, PI};

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use schemas::expert::{PRE_PUSH_M, PUSH_SHORT_M, step_toward};
use schemas::{Action, PhysicalAction};

use crate::objects::Kind;
use crate::scene::Scene;

/// How far through its task an expert is.
#[derive(Clone, Debug, PartialEq, Default)]
pub(crate) enum Progress {
    /// Stateless (Block Picking) or not started.
    #[default]
    Idle,
    /// Block Pushing: the line's three waypoints, the index of the next one, and where the
    /// gripper was when the last action was chosen (to notice a stall).
    Push {
        waypoints: [[f32; 3]; 3],
        yaw: f32,
        next: usize,
        last: Option<[f32; 3]>,
    },
    /// Block in Bowl.
    Bowl { phase: BowlPhase, lift: [f32; 3] },
    /// Clutter Grasping: the chosen object (by body origin at choice time), the noisy grasp.
    Clutter {
        object: usize,
        yaw: f32,
        dz: f32,
        lifting: Option<[f32; 3]>,
    },
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum BowlPhase {
    PreGrasp,
    Grasp,
    Lift,
    Release,
}

/// One expert step from the gripper toward `(target, target_yaw)` (the target clipped to the
/// workspace): the fingers at `moving` on the way, `arrive` on the step that lands; and
/// whether it lands ([`schemas::expert::step_toward`]).
fn toward(
    scene: &Scene,
    target: [f32; 3],
    target_yaw: f32,
    moving: f32,
    arrive: f32,
) -> (Action, bool) {
    let (pos, yaw) = scene.gripper_pose();
    let target = scene.workspace().clip(target);
    let d: [f32; 3] = std::array::from_fn(|i| target[i] - pos[i]);
    let (step, lands) = step_toward(d, target_yaw - yaw, moving, arrive);
    (step.encode(), lands)
}

/// The angle `a + k·period` nearest to `near`.
fn nearest_equivalent(a: f32, period: f32, near: f32) -> f32 {
    a + ((near - a) / period).round() * period
}

/// Block Picking: to the block's centre open, close on arrival; once holding, straight up.
pub(crate) fn block_picking(scene: &Scene) -> Option<Action> {
    if scene.held_object().is_some() {
        let up = PhysicalAction {
            open_ratio: 0.0,
            dx_m: 0.0,
            dy_m: 0.0,
            dz_m: PhysicalAction::DPOS_M,
            dtheta_rad: 0.0,
        };
        return Some(up.encode());
    }
    let block = scene.object_pose(0)?;
    let (_, yaw) = scene.gripper_pose();
    let yaw_t = nearest_equivalent(block.yaw, FRAC_PI_2, yaw);
    Some(toward(scene, block.position, yaw_t, 1.0, 0.0).0)
}

/// Block Pushing: pre-push 8 cm behind the block at z_min + 0.10, down to z_min + 0.02, push to
/// 3.5 cm short of the goal, half open, fingers across the push; then re-plan.
///
/// Two additions keep it out of the tray walls, which the reference's arm passes over: the
/// pre-push point is pulled in (down to 5 cm behind the block, still clear of it) so that it
/// stays 9 cm inside the tray centre, and a waypoint the gripper stalls short of (it moved
/// under 1 mm in the last step) counts as reached.
pub(crate) fn block_pushing(
    scene: &Scene,
    goal: [f32; 2],
    progress: &mut Progress,
) -> Option<Action> {
    let block = scene.object_pose(0)?;
    let z_min = scene.workspace().min[2];
    let centre = scene.workspace().centre();
    let (pos, yaw) = scene.gripper_pose();
    if !matches!(progress, Progress::Push { next, .. } if *next < 3) {
        let (dx, dy) = (goal[0] - block.position[0], goal[1] - block.position[1]);
        let n = (dx * dx + dy * dy).sqrt().max(1e-6);
        let (ux, uy) = (dx / n, dy / n);
        let [bx, by, _] = block.position;
        let behind = |d: f32| [bx - d * ux, by - d * uy];
        let inside =
            |p: [f32; 2]| (p[0] - centre[0]).abs() <= 0.09 && (p[1] - centre[1]).abs() <= 0.09;
        let mut d = PRE_PUSH_M;
        while d > 0.05 && !inside(behind(d)) {
            d -= 0.005;
        }
        let pre = behind(d);
        *progress = Progress::Push {
            waypoints: [
                [pre[0], pre[1], z_min + 0.10],
                [pre[0], pre[1], z_min + 0.02],
                [
                    goal[0] - PUSH_SHORT_M * ux,
                    goal[1] - PUSH_SHORT_M * uy,
                    z_min + 0.02,
                ],
            ],
            yaw: nearest_equivalent(uy.atan2(ux) + FRAC_PI_2, PI, yaw),
            next: 0,
            last: None,
        };
    }
    let Progress::Push {
        waypoints,
        yaw: yaw_t,
        next,
        last,
    } = progress
    else {
        return None;
    };
    let stalled = last.is_some_and(|l| {
        let moved = (0..3).map(|i| (pos[i] - l[i]).powi(2)).sum::<f32>().sqrt();
        moved < 0.001
    });
    if stalled {
        *next += 1;
        if *next >= 3 {
            *progress = Progress::Idle;
            return block_pushing(scene, goal, progress);
        }
    }
    *last = Some(pos);
    let (a, reached) = toward(scene, waypoints[*next], *yaw_t, 0.5, 0.5);
    if reached {
        *next += 1;
        *last = None;
    }
    Some(a)
}

/// Block in Bowl: pre-grasp 10 cm above the block, grasp, lift 10 cm, to 10 cm above the bowl,
/// open on arrival; loop.
pub(crate) fn block_in_bowl(scene: &Scene, progress: &mut Progress) -> Option<Action> {
    let block = scene.object_pose(0)?;
    let bowl = scene.object_pose(1)?;
    let holding = scene.held_object() == Some(0);
    let (_, yaw) = scene.gripper_pose();
    let yaw_t = nearest_equivalent(block.yaw, FRAC_PI_2, yaw);
    if !matches!(progress, Progress::Bowl { .. }) {
        *progress = Progress::Bowl {
            phase: BowlPhase::PreGrasp,
            lift: block.position,
        };
    }
    let Progress::Bowl { phase, lift } = progress else {
        return None;
    };
    if matches!(phase, BowlPhase::Lift | BowlPhase::Release) && !holding {
        *phase = BowlPhase::PreGrasp;
    }
    let [bx, by, bz] = block.position;
    let action = match *phase {
        BowlPhase::PreGrasp => {
            let (a, reached) = toward(scene, [bx, by, bz + 0.10], yaw_t, 1.0, 1.0);
            if reached {
                *phase = BowlPhase::Grasp;
            }
            a
        }
        BowlPhase::Grasp => {
            let (a, reached) = toward(scene, block.position, yaw_t, 1.0, 0.0);
            if reached {
                *phase = BowlPhase::Lift;
                *lift = [bx, by, bz + 0.10];
            }
            a
        }
        BowlPhase::Lift => {
            let (a, reached) = toward(scene, *lift, yaw, 0.0, 0.0);
            if reached {
                *phase = BowlPhase::Release;
            }
            a
        }
        BowlPhase::Release => {
            let [cx, cy, cz] = bowl.position;
            let (a, reached) = toward(scene, [cx, cy, cz + 0.10], yaw, 0.0, 1.0);
            if reached {
                *phase = BowlPhase::PreGrasp;
            }
            a
        }
    };
    Some(action)
}

/// Clutter Grasping, deliberately noisy: a random top object, its centre lowered by
/// U[−0.02, 0] m, a random yaw U[−π/2, π/2); open on the way, close on arrival, lift to 0.2 m.
pub(crate) fn clutter_grasping(
    scene: &Scene,
    progress: &mut Progress,
    rng: &mut ChaCha8Rng,
) -> Option<Action> {
    let valid = |p: &Progress| match p {
        Progress::Clutter { object, .. } => *object < scene.objects().len(),
        _ => false,
    };
    if !valid(progress) {
        let tops = top_objects(scene);
        if tops.is_empty() {
            return None;
        }
        let object = tops[rng.random_range(0..tops.len())];
        *progress = Progress::Clutter {
            object,
            yaw: rng.random_range(-FRAC_PI_2..FRAC_PI_2),
            dz: rng.random_range(-0.02..0.0),
            lifting: None,
        };
    }
    let Progress::Clutter {
        object,
        yaw,
        dz,
        lifting,
    } = progress
    else {
        return None;
    };
    let pose = scene.object_pose(*object)?;
    if let Some(lift) = *lifting {
        let (_, g_yaw) = scene.gripper_pose();
        let (a, reached) = toward(scene, lift, g_yaw, 0.0, 0.0);
        if reached {
            // The attempt is over (a success ends the episode first): choose again next step.
            *progress = Progress::Idle;
        }
        return Some(a);
    }
    let [x, y, z] = pose.position;
    let (a, reached) = toward(scene, [x, y, z + *dz], *yaw, 1.0, 0.0);
    if reached {
        *lifting = Some([x, y, 0.2]);
    }
    Some(a)
}

/// Objects with nothing above them: a ray down at their centre meets them first.
fn top_objects(scene: &Scene) -> Vec<usize> {
    let query = scene.query();
    (0..scene.objects().len())
        .filter(|i| {
            let Some(p) = scene.object_pose(*i) else {
                return false;
            };
            if p.kind == Kind::Bowl {
                return false;
            }
            let top = p.top_z + 0.01;
            let surface = scene.surface_z(&query, p.position[0], p.position[1], top);
            // The ray meets this object's own top (within its height) rather than another's.
            surface <= p.top_z + 1e-4 && surface > p.position[2] - 0.005
        })
        .collect()
}
