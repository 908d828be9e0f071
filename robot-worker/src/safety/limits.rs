//! Where the arm may go: target = current pose + the action's delta, clipped to the configured
//! workspace box (never outside it, whatever the action), and the wrist-3 limit that keeps the
//! last joint from winding past its range (docs/ROBOT.md §5.1, the lab's closed-loop env).
//!
//! ```
//! use robot_worker::safety::limits::{WorkspaceBox, target_pose};
//! use schemas::PhysicalAction;
//! let ws = WorkspaceBox { min: [-0.6, -0.15, -0.05], max: [-0.4, 0.05, 0.15] };
//! let here = [-0.5, -0.05, 0.10, std::f64::consts::PI, 0.0, 0.0];
//! let up = PhysicalAction { open_ratio: 1.0, dx_m: 0.0, dy_m: 0.0, dz_m: 0.05, dtheta_rad: 0.0 };
//! let t = target_pose(&here, 0.0, &up, &ws, 300f64.to_radians()).unwrap();
//! assert!((t.pose[2] - 0.15).abs() < 1e-12);
//! ```

use nalgebra::{Rotation3, UnitQuaternion, Vector3};
use schemas::PhysicalAction;

/// Where the TCP may go: an axis-aligned box in the robot base frame, metres.
pub type WorkspaceBox = schemas::Workspace<f64>;

/// The next target and what the safety layer changed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Target {
    /// `[x, y, z, rx, ry, rz]`: metres and an axis-angle vector, base frame.
    pub pose: [f64; 6],
    /// The position had to be clipped to the box.
    pub clipped: bool,
    /// The rotation was dropped by the wrist-3 limit.
    pub wrist_limited: bool,
}

/// A target that cannot be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SafetyError {
    /// The current pose is not finite (bad robot state): do not move; reconnect.
    #[error("current pose {0:?} is not finite: refusing to compute a target")]
    BadCurrentPose([f64; 6]),
    /// The configured box is malformed: fix deploy/robot.toml (`workspace`).
    #[error("workspace box {0:?} is malformed")]
    BadBox(WorkspaceBox),
}

fn finite_or_zero(v: f32) -> f64 {
    if v.is_finite() { f64::from(v) } else { 0.0 }
}

/// The axis-angle vector (angle in [0, π]) of a rotation, finite for every rotation.
///
/// nalgebra's `Rotation3::scaled_axis` takes `acos((trace − 1) / 2)`, which rounding pushes
/// just below −1 at an angle of π — and every tool-pointing-down pose is a rotation by π about
/// a horizontal axis. Through the quaternion and `atan2` there is no such edge.
pub fn rotation_vector(r: &Rotation3<f64>) -> [f64; 3] {
    let q = UnitQuaternion::from_rotation_matrix(r);
    let (w, v) = (q.w, q.imag());
    // q and −q are the same rotation: pick w ≥ 0 so that the angle is at most π.
    let (w, v) = if w < 0.0 { (-w, -v) } else { (w, v) };
    let n = v.norm();
    if n < 1e-15 {
        return [0.0; 3];
    }
    let angle = 2.0 * n.atan2(w);
    let axis = v / n;
    [axis.x * angle, axis.y * angle, axis.z * angle]
}

/// Target = current + delta, clipped to `ws`; the yaw turns about world +z unless the wrist-3
/// joint `q_wrist3` (radians) is past `±wrist3_limit` and the turn would take it further.
/// Non-finite action entries count as 0 (no motion on that axis).
pub fn target_pose(
    current: &[f64; 6],
    q_wrist3: f64,
    action: &PhysicalAction,
    ws: &WorkspaceBox,
    wrist3_limit: f64,
) -> Result<Target, SafetyError> {
    if current.iter().any(|v| !v.is_finite()) {
        return Err(SafetyError::BadCurrentPose(*current));
    }
    if !ws.is_valid() {
        return Err(SafetyError::BadBox(*ws));
    }
    let wanted = [
        current[0] + finite_or_zero(action.dx_m),
        current[1] + finite_or_zero(action.dy_m),
        current[2] + finite_or_zero(action.dz_m),
    ];
    let pos = ws.clip(wanted);
    let clipped = pos != wanted;

    let r = Rotation3::from_scaled_axis(Vector3::new(current[3], current[4], current[5]));
    let mut dtheta = finite_or_zero(action.dtheta_rad);
    // Turning about world z turns wrist 3 by dθ × (tool z · world z): −dθ when pointing down.
    let dq = dtheta * r[(2, 2)].signum();
    let wrist_limited = dtheta != 0.0
        && ((q_wrist3.is_finite() && q_wrist3 > wrist3_limit && dq > 0.0)
            || (q_wrist3.is_finite() && q_wrist3 < -wrist3_limit && dq < 0.0)
            || !q_wrist3.is_finite());
    if wrist_limited {
        dtheta = 0.0;
    }
    let rv = rotation_vector(&(Rotation3::from_axis_angle(&Vector3::z_axis(), dtheta) * r));
    Ok(Target {
        pose: [pos[0], pos[1], pos[2], rv[0], rv[1], rv[2]],
        clipped,
        wrist_limited,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f64::consts::PI;

    const WS: WorkspaceBox = WorkspaceBox {
        min: [-0.6, -0.15, -0.05],
        max: [-0.4, 0.05, 0.15],
    };

    fn act(dx: f32, dy: f32, dz: f32, dth: f32) -> PhysicalAction {
        PhysicalAction {
            open_ratio: 1.0,
            dx_m: dx,
            dy_m: dy,
            dz_m: dz,
            dtheta_rad: dth,
        }
    }

    fn any_f32() -> impl Strategy<Value = f32> {
        prop_oneof![
            8 => -0.2f32..0.2,
            1 => Just(f32::NAN),
            1 => Just(f32::INFINITY),
            1 => Just(f32::NEG_INFINITY),
            1 => proptest::num::f32::ANY,
        ]
    }

    proptest! {
        #[test]
        fn fuzzed_actions_never_leave_the_workspace_box(
            x in -1.5f64..0.5, y in -1.0f64..1.0, z in -0.5f64..1.0,
            rx in -4.0f64..4.0, ry in -4.0f64..4.0, rz in -4.0f64..4.0,
            q6 in -7.0f64..7.0,
            dx in any_f32(), dy in any_f32(), dz in any_f32(), dth in any_f32(),
        ) {
            let t = target_pose(&[x, y, z, rx, ry, rz], q6, &act(dx, dy, dz, dth), &WS, 300f64.to_radians()).unwrap();
            prop_assert!(WS.contains([t.pose[0], t.pose[1], t.pose[2]], 0.0), "{:?}", t);
            prop_assert!(t.pose.iter().all(|v| v.is_finite()));
        }
    }

    #[test]
    fn tool_down_rotations_of_pi_have_finite_round_tripping_rotation_vectors() {
        for k in 0..720 {
            let yaw = f64::from(k) * PI / 360.0;
            let r = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw)
                * Rotation3::from_axis_angle(&Vector3::x_axis(), PI);
            let v = rotation_vector(&r);
            assert!(v.iter().all(|x| x.is_finite()), "yaw {yaw}: {v:?}");
            let back = Rotation3::from_scaled_axis(Vector3::new(v[0], v[1], v[2]));
            assert!((back.matrix() - r.matrix()).abs().max() < 1e-9, "yaw {yaw}");
        }
        assert_eq!(rotation_vector(&Rotation3::identity()), [0.0; 3]);
    }

    #[test]
    fn a_delta_inside_the_box_is_applied_exactly() {
        let here = [-0.5, -0.05, 0.05, PI, 0.0, 0.0];
        let t = target_pose(&here, 0.0, &act(0.05, -0.05, 0.05, 0.0), &WS, 5.0).unwrap();
        assert!(!t.clipped);
        for (a, b) in t.pose[..3].iter().zip([-0.45, -0.1, 0.1]) {
            assert!((a - b).abs() < 1e-6);
        }
    }

    #[test]
    fn yaw_turns_about_world_z_and_keeps_the_tool_pointing_down() {
        let here = [-0.5, -0.05, 0.05, PI, 0.0, 0.0];
        let t = target_pose(
            &here,
            0.0,
            &act(0.0, 0.0, 0.0, std::f32::consts::FRAC_PI_4),
            &WS,
            5.0,
        )
        .unwrap();
        let r = Rotation3::from_scaled_axis(Vector3::new(t.pose[3], t.pose[4], t.pose[5]));
        assert!((r[(2, 2)] + 1.0).abs() < 1e-9, "tool z still points down");
        let yaw = r[(1, 0)].atan2(r[(0, 0)]);
        assert!((yaw - PI / 4.0).abs() < 1e-6, "{yaw}");
    }

    #[test]
    fn the_wrist3_limit_drops_only_turns_that_wind_further() {
        let down = [-0.5, -0.05, 0.05, PI, 0.0, 0.0];
        let limit = 300f64.to_radians();
        // Pointing down, +dθ about world z winds wrist 3 negatively.
        let t = target_pose(&down, -5.3, &act(0.0, 0.0, 0.0, 0.5), &WS, limit).unwrap();
        assert!(t.wrist_limited);
        let t = target_pose(&down, -5.3, &act(0.0, 0.0, 0.0, -0.5), &WS, limit).unwrap();
        assert!(!t.wrist_limited);
        let t = target_pose(&down, 5.3, &act(0.0, 0.0, 0.0, -0.5), &WS, limit).unwrap();
        assert!(t.wrist_limited);
        let t = target_pose(&down, 1.0, &act(0.0, 0.0, 0.0, 0.5), &WS, limit).unwrap();
        assert!(!t.wrist_limited);
    }

    #[test]
    fn a_non_finite_current_pose_is_refused() {
        let bad = [f64::NAN, 0.0, 0.0, PI, 0.0, 0.0];
        assert!(matches!(
            target_pose(&bad, 0.0, &act(0.0, 0.0, 0.0, 0.0), &WS, 5.0),
            Err(SafetyError::BadCurrentPose(_))
        ));
    }
}
