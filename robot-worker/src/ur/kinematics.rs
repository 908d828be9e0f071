//! UR arm kinematics: the Denavit–Hartenberg tables of the UR5 (CB3) and the UR5e, forward
//! kinematics from joint angles to the flange, and an inverse that follows a path (damped
//! least squares from the previous joint angles, so the arm never jumps to another branch).
//!
//! The fake uses both directions to report joint angles that agree with the TCP pose; the
//! start-up check uses the forward direction to verify a real robot's TCP offset.

use nalgebra::{Isometry3, Matrix6, Rotation3, Translation3, UnitQuaternion, Vector3, Vector6};

/// A robot model's DH parameters (standard convention: Rz(θ) Tz(d) Tx(a) Rx(α)).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArmModel {
    /// Its name as the dashboard's `get robot model` reports it.
    pub name: &'static str,
    pub d: [f64; 6],
    pub a: [f64; 6],
    pub alpha: [f64; 6],
}

const HALF_PI: f64 = std::f64::consts::FRAC_PI_2;

/// The UR5 (CB3), UR's published DH table.
pub const UR5: ArmModel = ArmModel {
    name: "UR5",
    d: [0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823],
    a: [0.0, -0.425, -0.39225, 0.0, 0.0, 0.0],
    alpha: [HALF_PI, 0.0, 0.0, HALF_PI, -HALF_PI, 0.0],
};

/// The UR5e, UR's published DH table.
pub const UR5E: ArmModel = ArmModel {
    name: "UR5e",
    d: [0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996],
    a: [0.0, -0.425, -0.3922, 0.0, 0.0, 0.0],
    alpha: [HALF_PI, 0.0, 0.0, HALF_PI, -HALF_PI, 0.0],
};

/// A pose as UR writes it (x, y, z in metres, then an axis-angle rotation vector).
pub fn pose_to_isometry(p: &[f64; 6]) -> Isometry3<f64> {
    let r = Rotation3::from_scaled_axis(Vector3::new(p[3], p[4], p[5]));
    Isometry3::from_parts(
        Translation3::new(p[0], p[1], p[2]),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

/// The UR pose of an isometry.
pub fn isometry_to_pose(t: &Isometry3<f64>) -> [f64; 6] {
    let v = crate::safety::limits::rotation_vector(&t.rotation.to_rotation_matrix());
    [
        t.translation.x,
        t.translation.y,
        t.translation.z,
        v[0],
        v[1],
        v[2],
    ]
}

/// The yaw about base +z of a UR pose's orientation, radians.
pub fn yaw_of(pose: &[f64; 6]) -> f64 {
    let r = Rotation3::from_scaled_axis(Vector3::new(pose[3], pose[4], pose[5]));
    r[(1, 0)].atan2(r[(0, 0)])
}

/// An angle wrapped into (−π, π].
pub fn wrap_to_pi(a: f64) -> f64 {
    let tau = std::f64::consts::TAU;
    let w = (a + std::f64::consts::PI).rem_euclid(tau) - std::f64::consts::PI;
    if w <= -std::f64::consts::PI {
        w + tau
    } else {
        w
    }
}

impl ArmModel {
    /// The arm a controller of `series` drives here: the UR5 on CB3, the UR5e on the e-Series.
    pub fn of(series: crate::ur::rtde::fields::Series) -> ArmModel {
        match series {
            crate::ur::rtde::fields::Series::Cb3 => UR5,
            crate::ur::rtde::fields::Series::ESeries => UR5E,
        }
    }

    /// The frame of each joint's output, base → flange (six frames).
    fn frames(&self, q: &[f64; 6]) -> [Isometry3<f64>; 6] {
        let mut t = Isometry3::identity();
        let mut out = [Isometry3::identity(); 6];
        for i in 0..6 {
            let rz = Isometry3::rotation(Vector3::z() * q[i]);
            let tz = Isometry3::translation(0.0, 0.0, self.d[i]);
            let tx = Isometry3::translation(self.a[i], 0.0, 0.0);
            let rx = Isometry3::rotation(Vector3::x() * self.alpha[i]);
            t = t * rz * tz * tx * rx;
            out[i] = t;
        }
        out
    }

    /// The flange's pose for joint angles `q`, base frame.
    pub fn flange(&self, q: &[f64; 6]) -> Isometry3<f64> {
        self.frames(q)[5]
    }

    /// The TCP's UR pose for joint angles `q` and the TCP offset (flange frame, UR pose).
    pub fn tcp_pose(&self, q: &[f64; 6], tcp_offset: &[f64; 6]) -> [f64; 6] {
        isometry_to_pose(&(self.flange(q) * pose_to_isometry(tcp_offset)))
    }

    /// The geometric Jacobian at `q` (linear rows first), base frame.
    fn jacobian(&self, q: &[f64; 6]) -> Matrix6<f64> {
        let frames = self.frames(q);
        let tip = frames[5].translation.vector;
        let mut j = Matrix6::zeros();
        for i in 0..6 {
            let (z, o) = if i == 0 {
                (Vector3::z(), Vector3::zeros())
            } else {
                let f = &frames[i - 1];
                (f.rotation * Vector3::z(), f.translation.vector)
            };
            let lin = z.cross(&(tip - o));
            j.fixed_view_mut::<3, 1>(0, i).copy_from(&lin);
            j.fixed_view_mut::<3, 1>(3, i).copy_from(&z);
        }
        j
    }

    /// Joint angles that put the TCP at `pose`, found from `seed` (the previous angles) by
    /// damped least squares; `None` when it does not converge (out of reach or singular).
    pub fn inverse(
        &self,
        pose: &[f64; 6],
        tcp_offset: &[f64; 6],
        seed: &[f64; 6],
    ) -> Option<[f64; 6]> {
        const LAMBDA2: f64 = 1e-4;
        const TOLERANCE: f64 = 1e-10;
        let goal = pose_to_isometry(pose) * pose_to_isometry(tcp_offset).inverse();
        let mut q = *seed;
        for _ in 0..100 {
            let now = self.flange(&q);
            let dp = goal.translation.vector - now.translation.vector;
            let dr = (goal.rotation * now.rotation.inverse()).scaled_axis();
            let e = Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z);
            if e.norm_squared() < TOLERANCE * TOLERANCE {
                return Some(q);
            }
            let j = self.jacobian(&q);
            let jjt = j * j.transpose() + Matrix6::identity() * LAMBDA2;
            let step = j.transpose() * jjt.lu().solve(&e)?;
            for (qi, s) in q.iter_mut().zip(step.iter()) {
                *qi += s;
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const OFFSET: [f64; 6] = [0.0, 0.0, 0.163, 0.0, 0.0, 0.0];

    fn close(a: &[f64; 6], b: &[f64; 6], tol: f64) -> bool {
        let (ta, tb) = (pose_to_isometry(a), pose_to_isometry(b));
        (ta.translation.vector - tb.translation.vector).norm() < tol
            && ta.rotation.angle_to(&tb.rotation) < tol
    }

    #[test]
    fn the_zero_pose_is_the_arm_stretched_along_minus_x() {
        // All joints at 0: the UR arm lies along −x of the base at shoulder height, the
        // flange facing along −y after the wrist offsets.
        let f = UR5.flange(&[0.0; 6]);
        let t = f.translation.vector;
        assert!((t.x - (-0.425 - 0.39225)).abs() < 1e-9, "{t}");
        assert!((t.y - (-(0.10915 + 0.0823))).abs() < 1e-9, "{t}");
        assert!((t.z - (0.089159 - 0.09465)).abs() < 1e-9, "{t}");
    }

    #[test]
    fn the_inverse_reaches_poses_along_a_path_without_jumping() {
        for model in [UR5, UR5E] {
            let mut q = [0.0, -1.571, 1.571, -1.571, -1.571, 0.0];
            for k in 0..50 {
                let s = f64::from(k) / 49.0;
                let pose = [
                    -0.5 + 0.2 * s,
                    -0.05 - 0.2 * s,
                    0.2 - 0.1 * s,
                    std::f64::consts::PI,
                    0.0,
                    0.0,
                ];
                let next = model.inverse(&pose, &OFFSET, &q).expect("reachable");
                assert!(
                    close(&model.tcp_pose(&next, &OFFSET), &pose, 1e-8),
                    "{}",
                    model.name
                );
                if k > 0 {
                    let jump = next
                        .iter()
                        .zip(&q)
                        .map(|(a, b)| (a - b).abs())
                        .fold(0.0, f64::max);
                    assert!(jump < 0.1, "{}: joint jump {jump} rad", model.name);
                }
                q = next;
            }
        }
    }

    #[test]
    fn an_unreachable_pose_has_no_inverse() {
        let far = [2.0, 0.0, 0.2, std::f64::consts::PI, 0.0, 0.0];
        assert_eq!(
            UR5.inverse(&far, &OFFSET, &[0.0, -1.571, 1.571, -1.571, -1.571, 0.0]),
            None
        );
    }
}
