//! Expert success over 50 seeded episodes per task (issue 5): ≥ 98 % Block Picking, ≥ 95 %
//! Block Pushing and Block in Bowl, ≥ 85 % Clutter Grasping.
#![allow(clippy::unwrap_used)]

use schemas::Env;
use schemas::Task;
use sim_worker::{MAX_STEPS, SimConfig, SimEnv};

/// Successes out of 50 expert episodes, seeds 1000..1050, and the mean episode length.
fn expert_successes(task: Task) -> (usize, f64) {
    let mut env = SimEnv::new(SimConfig::new(task));
    let (mut wins, mut steps) = (0, 0);
    for seed in 1000..1050 {
        env.reset(seed).unwrap();
        for _ in 0..MAX_STEPS {
            let a = env
                .expert_action()
                .expect("the expert always has an action");
            let s = env.step(a).unwrap();
            steps += 1;
            if s.done {
                wins += usize::from(s.success);
                break;
            }
        }
    }
    (wins, steps as f64 / 50.0)
}

fn check(task: Task, at_least: usize) {
    let (wins, mean_len) = expert_successes(task);
    println!("{task}: {wins}/50 expert successes, mean length {mean_len:.1} steps");
    assert!(wins >= at_least, "{task}: {wins}/50 < {at_least}/50");
}

#[test]
fn block_picking_expert_succeeds_at_least_98_percent() {
    check(Task::BlockPicking, 49);
}

#[test]
fn block_pushing_expert_succeeds_at_least_95_percent() {
    check(Task::BlockPushing, 48);
}

#[test]
fn block_in_bowl_expert_succeeds_at_least_95_percent() {
    check(Task::BlockInBowl, 48);
}

#[test]
fn clutter_grasping_expert_succeeds_at_least_85_percent() {
    check(Task::ClutterGrasping, 43);
}
