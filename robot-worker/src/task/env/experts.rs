//! The robot env's experts, on what the cameras last saw: Block Picking's and Clutter
//! Grasping's grasp expert (over the highest top face, down, close, lift; up and look again
//! after a miss), and Block Pushing's and Block in Bowl's plans followed waypoint by waypoint
//! ([`crate::task::expert`]).

use schemas::{Action, PhysicalAction, Task};

use super::{CLUTTER_YAWS, LIFT, RobotEnv, SIDE, clear_above, signed_unit};
use crate::camera::CameraSource;
use crate::gripper::STROKE_M;
use crate::task::expert::{self, Plan, Waypoint};
use crate::task::{grasp, reward};
use crate::ur::kinematics::yaw_of;

impl<C: CameraSource> RobotEnv<C> {
    /// Block Pushing's expert plan from the last look: the block (the bin map's object) to
    /// the goal.
    fn push_plan(&self) -> Option<Vec<Waypoint>> {
        let goal = self.goal?;
        let e = &self.cfg.env;
        let map = self
            .bin_map()
            .inspect_err(|err| tracing::warn!("expert: no bin map: {err}"))
            .ok()??;
        let (block, _) = reward::object(&map, e.empty_height_m as f32, e.empty_pixels as usize)?;
        Some(expert::push_plan(block, goal, e.floor_z))
    }

    /// The lowest TCP height an expert grasps at: the fingertips on the bin floor, and never
    /// below the workspace (the arm is clipped there, and a plan aiming lower never arrives).
    fn lowest_grasp_z(&self) -> f64 {
        let tips_on_floor = self.cfg.env.floor_z + self.cfg.gripper.fingertips_below_tcp_m;
        tips_on_floor.max(self.robot.workspace().min[2])
    }

    /// Block in Bowl's expert plan from the last look: the bowl by its rim, the block as what
    /// else stands on the floor (with its yaw), or only the carry when `holding`.
    fn bowl_plan(&self, holding: bool) -> Option<Vec<Waypoint>> {
        let e = &self.cfg.env;
        let lowest = self.lowest_grasp_z();
        let map = self
            .bin_map()
            .inspect_err(|err| tracing::warn!("expert: no bin map: {err}"))
            .ok()??;
        let bowl = reward::bowl(&map)?;
        let clear = reward::BOWL_RIM_RADIUS_M + 0.015;
        let away = |p: [f32; 2]| (p[0] - bowl.center[0]).hypot(p[1] - bowl.center[1]) > clear;
        let pixels = map.pixels(|p, h| h > e.empty_height_m as f32 && away(p));
        if holding {
            return Some(expert::bowl_plan(
                [0.0; 2],
                0.0,
                0.0,
                bowl.center,
                e.floor_z,
                lowest,
                true,
            ));
        }
        if pixels.len() < e.empty_pixels as usize {
            return None;
        }
        let n = pixels.len() as f32;
        let c = pixels
            .iter()
            .fold([0.0f32; 2], |s, (p, _)| [s[0] + p[0] / n, s[1] + p[1] / n]);
        let top = pixels.iter().map(|(_, h)| *h).fold(0.0, f32::max);
        let face: Vec<_> = pixels
            .into_iter()
            .filter(|(_, h)| *h > top - 0.01)
            .collect();
        let yaw = expert::square_yaw(&face, c);
        Some(expert::bowl_plan(
            c,
            top,
            yaw,
            bowl.center,
            e.floor_z,
            lowest,
            false,
        ))
    }

    /// Block Pushing and Block in Bowl: the next waypoint of the task's plan.
    pub(super) fn planned_expert_action(&mut self) -> Option<Action> {
        let task = self.cfg.env.task;
        let tcp = self.seen.as_ref()?.tcp;
        let ws = *self.robot.workspace();
        let holding = task == Task::BlockInBowl && self.expert_holding()?;
        let mut plan = std::mem::replace(&mut self.plan, Plan::Idle);
        let a = expert::follow(&mut plan, &tcp, &ws, || match task {
            Task::BlockPushing => self.push_plan(),
            _ => self.bowl_plan(holding),
        });
        self.plan = plan;
        a
    }

    /// Whether the gripper holds something, as the expert reads it.
    fn expert_holding(&mut self) -> Option<bool> {
        self.robot
            .gripper()
            .is_holding()
            .inspect_err(|e| tracing::warn!("expert: gripper not readable: {e}"))
            .ok()
    }

    /// Block Picking and Clutter Grasping: lift what is held; after a miss, rise clear of the
    /// target and look again; otherwise go to the target's top face and close on it.
    pub(super) fn grasp_expert_action(&mut self) -> Option<Action> {
        let (tcp, fingers_open) = {
            let seen = self.seen.as_ref()?;
            (seen.tcp, f64::from(seen.fingers.1))
        };
        if self.expert_holding()? {
            return Some(LIFT.encode());
        }
        if let Some(up) = self.retry_after_miss(tcp, fingers_open < STROKE_M / 4.0) {
            return Some(up);
        }
        let clear = self
            .expert_target
            .is_none_or(|[_, _, top]| tcp[2] > clear_above(top));
        if clear && !self.bin_is_empty() {
            self.aim_at_top_face(tcp)?;
        }
        self.approach_target(tcp)
    }

    /// After closing on nothing, or a finger resting on something below the force limit: rise
    /// open until clear of the target (`Some` while rising), then forget it.
    fn retry_after_miss(&mut self, tcp: [f64; 6], closed: bool) -> Option<Action> {
        let pressed = self
            .expert_descent
            .take()
            .is_some_and(|(from, down)| from - tcp[2] < 0.5 * down);
        if let (true, Some([_, _, top])) = (closed || pressed, self.expert_target) {
            let ceiling = self.robot.workspace().max[2] - 0.005;
            self.expert_retry_z = Some((clear_above(top) + 0.005).min(ceiling));
        }
        let z = self.expert_retry_z?;
        if tcp[2] < z {
            let up = PhysicalAction {
                open_ratio: 1.0,
                ..LIFT
            };
            return Some(up.encode());
        }
        self.expert_retry_z = None;
        self.expert_target = None;
        None
    }

    /// Sets the target from the top face of the highest object under the gripper, and the
    /// yaw to grasp it at.
    fn aim_at_top_face(&mut self, tcp: [f64; 6]) -> Option<()> {
        let e = &self.cfg.env;
        let seen = self.seen.as_ref()?;
        let heights: Vec<f32> = seen.scene.iter().map(|d| tcp[2] as f32 - d).collect();
        let above = (e.floor_z + e.empty_height_m) as f32;
        // The object's top face: the pixels within 1 cm of the highest one, joined to it.
        let face = grasp::top_face(&self.view, &heights, above, 0.01)?;
        let (cx, cy) = (
            tcp[0] + f64::from(face.centre[0]),
            tcp[1] + f64::from(face.centre[1]),
        );
        let top = f64::from(face.top);
        self.expert_target = Some([cx, cy, top]);
        // Block Picking: the fingers square with the block's top face (the reference uses
        // the block's yaw). Clutter Grasping: the reference's random yaw, turned to the
        // nearest one whose open fingers clear the neighbours (drawn again after a protective
        // stop).
        self.expert_yaw = if self.cfg.env.task == Task::BlockPicking {
            let xy: Vec<_> = face
                .pixels
                .iter()
                .map(|&i| {
                    let (dx, dy) = self.view.pixel_offset(i / SIDE, i % SIDE);
                    let p = [
                        (tcp[0] + f64::from(dx)) as f32,
                        (tcp[1] + f64::from(dy)) as f32,
                    ];
                    (p, heights[i])
                })
                .collect();
            expert::square_yaw(&xy, [cx as f32, cy as f32])
        } else {
            let start = signed_unit(&mut self.expert_rng) * std::f64::consts::FRAC_PI_2;
            let tips_below = self.cfg.gripper.fingertips_below_tcp_m;
            let tips_z = (expert::grasp_z(top, self.lowest_grasp_z()) - tips_below) as f32;
            grasp::clearest_yaw(&self.view, &heights, &face, tips_z, start, CLUTTER_YAWS)
        };
        Some(())
    }

    /// Over the target turning to its yaw, then down to the grasp height, then close.
    fn approach_target(&mut self, tcp: [f64; 6]) -> Option<Action> {
        let [x, y, top] = self.expert_target?;
        let (dx, dy) = (x - tcp[0], y - tcp[1]);
        let grasp_z = expert::grasp_z(top, self.lowest_grasp_z());
        let step = |v: f64| v.clamp(-0.05, 0.05) as f32;
        // Turn while approaching (the shortest way, at most π/4 a step).
        let mut dyaw = (self.expert_yaw - yaw_of(&tcp)).rem_euclid(std::f64::consts::PI);
        if dyaw > std::f64::consts::FRAC_PI_2 {
            dyaw -= std::f64::consts::PI;
        }
        let turn = dyaw.clamp(-std::f64::consts::FRAC_PI_4, std::f64::consts::FRAC_PI_4) as f32;
        let a = if dx.hypot(dy) > 0.004 {
            PhysicalAction {
                open_ratio: 1.0,
                dx_m: step(dx),
                dy_m: step(dy),
                dz_m: 0.0,
                dtheta_rad: turn,
            }
        } else if tcp[2] > grasp_z + 0.005 {
            let dz_m = step(grasp_z - tcp[2]);
            self.expert_descent = Some((tcp[2], -f64::from(dz_m)));
            PhysicalAction {
                open_ratio: 1.0,
                dx_m: step(dx),
                dy_m: step(dy),
                dz_m,
                dtheta_rad: turn,
            }
        } else {
            PhysicalAction { dz_m: 0.0, ..LIFT }
        };
        Some(a.encode())
    }
}
