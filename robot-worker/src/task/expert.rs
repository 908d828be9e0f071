//! Block Pushing's and Block in Bowl's scripted experts on the robot (docs/REFERENCE.md §4.4),
//! planned from what the cameras see ([`crate::task::reward::BinMap`]).
//!
//! A plan is a list of [`Waypoint`]s; each step moves toward the next one by at most 5 cm and
//! π/4 per axis (the shared step rule), the gripper keeps its "moving" opening on the way and
//! takes its "arrival" opening on the step that lands there. When the last waypoint is
//! reached the plan is made again from a new look (after a push, from where the block went).
//!
//! - **Block Pushing** ([`push_plan`]): on the line from the goal through the block, 8 cm behind
//!   the block at 11 cm above the floor, down to 3 cm, then to 3.5 cm short of the goal; the
//!   fingers half open and turned across the push.
//! - **Block in Bowl** ([`bowl_plan`]): over the block, down to 2 cm below its top (open),
//!   close, lift to 15 cm, over the bowl's centre, open. The block's yaw (up to its 90°
//!   symmetry) comes from its top face ([`square_yaw`]), so the open fingers clear its corners.
//!
//! ```
//! use robot_worker::task::expert::{Plan, follow, push_plan};
//! use robot_worker::safety::limits::WorkspaceBox;
//! let ws = WorkspaceBox { min: [-1.0, -1.0, -0.09], max: [1.0, 1.0, 0.2] };
//! let tcp = [-0.5, -0.2, 0.0, std::f64::consts::PI, 0.0, 0.0];
//! let mut plan = Plan::Idle;
//! let a = follow(&mut plan, &tcp, &ws, || Some(push_plan([-0.5, -0.2], [-0.4, -0.2], -0.1)));
//! // The first waypoint is behind the block (−x side): the first step goes −x.
//! assert!(a.unwrap().decode().dx_m < 0.0);
//! ```

use schemas::expert::{self, PRE_PUSH_M, PUSH_SHORT_M};
use schemas::{Action, PhysicalAction};

use crate::safety::limits::WorkspaceBox;
use crate::ur::kinematics::{wrap_to_pi, yaw_of};

/// TCP heights above the floor: approach, pushing, carrying, metres.
pub const APPROACH_Z_M: f64 = 0.11;
pub const PUSH_Z_M: f64 = 0.03;
pub const CARRY_Z_M: f64 = 0.15;
/// The grasp height below the block's top, metres (as Block Picking's expert).
pub const GRASP_BELOW_TOP_M: f64 = 0.02;

/// One point of a plan: where the TCP goes and how open the fingers are.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Waypoint {
    /// x, y, z (base frame, metres) and yaw about base +z (radians).
    pub pose: [f64; 4],
    /// The opening on the way (1 open, 0 closed).
    pub moving: f32,
    /// The opening on the step that arrives.
    pub arrive: f32,
}

/// The expert's plan.
#[derive(Clone, Debug, PartialEq)]
pub enum Plan {
    /// Nothing planned: the next action plans from a new look.
    Idle,
    Waypoints {
        points: Vec<Waypoint>,
        next: usize,
    },
}

/// One step from the TCP toward `w` (its position clipped to `ws`), and whether it lands there
/// ([`schemas::expert::step_toward`]).
pub fn step_toward(tcp: &[f64; 6], w: &Waypoint, ws: &WorkspaceBox) -> (PhysicalAction, bool) {
    let target = ws.clip([w.pose[0], w.pose[1], w.pose[2]]);
    let d: [f32; 3] = std::array::from_fn(|i| (target[i] - tcp[i]) as f32);
    let dyaw = wrap_to_pi(w.pose[3] - yaw_of(tcp)) as f32;
    expert::step_toward(d, dyaw, w.moving, w.arrive)
}

/// The next action of `plan`, planning with `make` when it is idle; `None` when there is
/// nothing to plan from.
pub fn follow(
    plan: &mut Plan,
    tcp: &[f64; 6],
    ws: &WorkspaceBox,
    make: impl FnOnce() -> Option<Vec<Waypoint>>,
) -> Option<Action> {
    if *plan == Plan::Idle {
        let points = make().filter(|p| !p.is_empty())?;
        *plan = Plan::Waypoints { points, next: 0 };
    }
    let Plan::Waypoints { points, next } = plan else {
        return None;
    };
    let w = points.get(*next).copied()?;
    let (a, reached) = step_toward(tcp, &w, ws);
    if reached {
        *next += 1;
        if *next >= points.len() {
            *plan = Plan::Idle;
        }
    }
    Some(a.encode())
}

/// Block Pushing: pre-push, push-start, push-end for the block at `block` and the goal at
/// `goal` (base x, y), the floor at `floor_z`.
pub fn push_plan(block: [f32; 2], goal: [f32; 2], floor_z: f64) -> Vec<Waypoint> {
    let (dx, dy) = (goal[0] - block[0], goal[1] - block[1]);
    let n = dx.hypot(dy).max(1e-6);
    let dir = [f64::from(dx / n), f64::from(dy / n)];
    // The fingers' closing axis across the push, in (−π/2, π/2].
    let mut yaw = wrap_to_pi(dir[1].atan2(dir[0]) + std::f64::consts::FRAC_PI_2);
    if yaw > std::f64::consts::FRAC_PI_2 {
        yaw -= std::f64::consts::PI;
    } else if yaw <= -std::f64::consts::FRAC_PI_2 {
        yaw += std::f64::consts::PI;
    }
    let b = [f64::from(block[0]), f64::from(block[1])];
    let g = [f64::from(goal[0]), f64::from(goal[1])];
    let back = f64::from(PRE_PUSH_M);
    let short = f64::from(PUSH_SHORT_M);
    let start = [b[0] - dir[0] * back, b[1] - dir[1] * back];
    let end = [g[0] - dir[0] * short, g[1] - dir[1] * short];
    let at = |xy: [f64; 2], z: f64| Waypoint {
        pose: [xy[0], xy[1], floor_z + z, yaw],
        moving: 0.5,
        arrive: 0.5,
    };
    vec![
        at(start, APPROACH_Z_M),
        at(start, PUSH_Z_M),
        at(end, PUSH_Z_M),
    ]
}

/// The TCP's grasp height for an object whose top is at `top_z`: [`GRASP_BELOW_TOP_M`] below
/// it, never below `lowest_z` (the fingertips on the floor, the TCP inside the workspace).
pub fn grasp_z(top_z: f64, lowest_z: f64) -> f64 {
    (top_z - GRASP_BELOW_TOP_M).max(lowest_z)
}

/// Block in Bowl: pick the block (centre `block`, top `top` above the floor, yaw `yaw`) at
/// [`grasp_z`] and drop it over the bowl's centre `bowl`; when `holding`, only the carry and
/// the release.
pub fn bowl_plan(
    block: [f32; 2],
    top: f32,
    yaw: f64,
    bowl: [f32; 2],
    floor_z: f64,
    lowest_z: f64,
    holding: bool,
) -> Vec<Waypoint> {
    let b = [f64::from(block[0]), f64::from(block[1])];
    let top_z = floor_z + f64::from(top);
    let grasp_z = grasp_z(top_z, lowest_z);
    let w = |x: f64, y: f64, z: f64, moving: f32, arrive: f32| Waypoint {
        pose: [x, y, z, yaw],
        moving,
        arrive,
    };
    let carry = floor_z + CARRY_Z_M;
    let (bx, by) = (f64::from(bowl[0]), f64::from(bowl[1]));
    let mut points = Vec::new();
    if !holding {
        points.push(w(b[0], b[1], top_z + 0.06, 1.0, 1.0));
        points.push(w(b[0], b[1], grasp_z, 1.0, 0.0));
        points.push(w(b[0], b[1], carry, 0.0, 0.0));
    }
    points.push(w(bx, by, carry, 0.0, 1.0));
    points
}

/// The yaw of a square seen from above, in (−π/4, π/4]: its farthest pixel from `center` is a
/// corner, 45° off an edge.
pub fn square_yaw(pixels: &[([f32; 2], f32)], center: [f32; 2]) -> f64 {
    let far = pixels.iter().max_by(|(a, _), (b, _)| {
        let da = (a[0] - center[0]).hypot(a[1] - center[1]);
        let db = (b[0] - center[0]).hypot(b[1] - center[1]);
        da.total_cmp(&db)
    });
    let Some(([x, y], _)) = far else {
        return 0.0;
    };
    let corner = f64::from(y - center[1]).atan2(f64::from(x - center[0]));
    let q = std::f64::consts::FRAC_PI_2;
    let mut yaw = (corner - std::f64::consts::FRAC_PI_4).rem_euclid(q);
    if yaw > q / 2.0 {
        yaw -= q;
    }
    yaw
}

#[cfg(test)]
mod tests {
    use super::*;

    const WS: WorkspaceBox = WorkspaceBox {
        min: [-1.0, -1.0, -0.09],
        max: [1.0, 1.0, 0.3],
    };

    #[test]
    fn the_push_starts_behind_the_block_and_ends_short_of_the_goal_across_the_fingers() {
        let p = push_plan([0.0, 0.0], [0.0, 0.1], -0.1);
        assert_eq!(p.len(), 3);
        assert!((p[0].pose[1] + 0.08).abs() < 1e-6 && (p[0].pose[2] - 0.01).abs() < 1e-6);
        assert!((p[1].pose[2] + 0.07).abs() < 1e-6);
        assert!((p[2].pose[1] - 0.065).abs() < 1e-6);
        // Pushing along +y: the closing axis is along x (yaw 0 or π ≡ 0 in (−π/2, π/2]).
        assert!(p.iter().all(|w| w.pose[3].abs() < 1e-6 && w.moving == 0.5));
    }

    #[test]
    fn following_a_plan_lands_on_each_waypoint_and_plans_again_at_the_end() {
        let mut plan = Plan::Idle;
        let mut tcp = [0.0, 0.0, 0.1, std::f64::consts::PI, 0.0, 0.0];
        let points = vec![
            Waypoint {
                pose: [0.12, 0.0, 0.1, 0.0],
                moving: 1.0,
                arrive: 0.0,
            },
            Waypoint {
                pose: [0.12, 0.0, 0.0, 0.0],
                moving: 0.0,
                arrive: 0.0,
            },
        ];
        let mut opens = Vec::new();
        for _ in 0..5 {
            let a = follow(&mut plan, &tcp, &WS, || Some(points.clone()))
                .unwrap()
                .decode();
            tcp[0] += f64::from(a.dx_m);
            tcp[2] += f64::from(a.dz_m);
            opens.push(a.open_ratio);
        }
        assert!(
            (tcp[0] - 0.12).abs() < 1e-6 && tcp[2].abs() < 1e-6,
            "{tcp:?}"
        );
        // 5 + 5 + 2 cm (the last closes on arrival), then 5 + 5 cm down.
        assert_eq!(opens, vec![1.0, 1.0, 0.0, 0.0, 0.0]);
        assert_eq!(plan, Plan::Idle);
    }

    #[test]
    fn a_square_s_yaw_comes_from_its_corner() {
        for yaw in [-0.6f64, -0.2, 0.0, 0.3, 0.7] {
            let (s, c) = yaw.sin_cos();
            let mut px = Vec::new();
            for i in -10..=10 {
                for j in -10..=10 {
                    let (u, v) = (f64::from(i) * 0.0025, f64::from(j) * 0.0025);
                    px.push(([(c * u - s * v) as f32, (s * u + c * v) as f32], 0.05));
                }
            }
            let got = square_yaw(&px, [0.0, 0.0]);
            assert!((got - yaw).abs() < 0.05, "{yaw}: {got}");
        }
    }

    #[test]
    fn the_bowl_plan_picks_lifts_and_releases_over_the_bowl() {
        let p = bowl_plan([0.0, 0.0], 0.05, 0.1, [0.1, 0.1], -0.1, -0.09, false);
        assert_eq!(p.len(), 4);
        assert_eq!((p[1].moving, p[1].arrive), (1.0, 0.0), "closes on arrival");
        assert!((p[1].pose[2] - (-0.07)).abs() < 1e-6);
        assert_eq!(
            (p[3].moving, p[3].arrive),
            (0.0, 1.0),
            "opens over the bowl"
        );
        assert_eq!(
            bowl_plan([0.0, 0.0], 0.05, 0.1, [0.1, 0.1], -0.1, -0.09, true).len(),
            1
        );
    }
}
