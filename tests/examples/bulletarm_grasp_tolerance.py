"""Block Picking's grasp tolerance in BulletArm, the paper's simulator, on the same grid as
`cargo run --release -p sim-worker --example grasp_tolerance`: the block at an offset from the
gripper along x and y and at a yaw error, the gripper descends open to the block's
mid-height (4 steps: 3 x 5 cm, 2.5 cm), closes, and lifts 4 x 5 cm; '#' when the env's own
success test holds (holding the block with the gripper above 0.15 m), '.' when not.

Setup (read-only use of the reference, nothing of it is copied into this repository):
    git clone https://github.com/pointW/helping_hands_rl_envs /tmp/bulletarm
    git -C /tmp/bulletarm checkout 0e8fe1cd   # the commit pointW/equi_rl pins
    python3 -m venv /tmp/bulletarm-venv
    /tmp/bulletarm-venv/bin/pip install pybullet numpy scipy scikit-image scikit-learn \
        matplotlib attrdict GitPython tqdm
Run:
    /tmp/bulletarm-venv/bin/python tests/examples/bulletarm_grasp_tolerance.py /tmp/bulletarm [--commanded]
Offsets are from where the gripper really ends its descent (BulletArm's IK stops it a few
millimetres from the commanded point), as in our grid; --commanded measures them from the
commanded point instead.
"""
import collections
import collections.abc
import sys

# attrdict (imported by BulletArm) predates Python 3.10's removal of these aliases.
for _name in ("Mapping", "MutableMapping", "Sequence"):
    setattr(collections, _name, getattr(collections.abc, _name))

import numpy as np  # noqa: E402
import pybullet as pb  # noqa: E402

OFFSETS_M = [0.0, 0.005, 0.01, 0.015, 0.02, 0.025, 0.03]
YAWS_DEG = [0, 15, 30, 45]
# equi_rl's close-loop settings for Block Picking (its utils/parameters.py and env wrapper).
CONFIG = {
    "workspace": np.asarray([[0.3, 0.6], [-0.15, 0.15], [0.01, 0.25]]),
    "max_steps": 50, "obs_size": 128, "fast_mode": True, "action_sequence": "pxyzr",
    "render": False, "num_objects": 1, "random_orientation": False, "robot": "panda",
    "workspace_check": "point", "object_scale_range": (1, 1), "hard_reset_freq": 1000,
    "physics_mode": "fast", "view_type": "camera_center_xyz", "obs_type": "pixel",
    "transparent_bin": True, "collision_penalty": False, "seed": 1,
}


def descend(env):
    """From the home pose, down open to the block's mid-height (4 steps: 3 x 5 cm, 2.5 cm)."""
    for dz in [-0.05, -0.05, -0.05, -0.025]:
        env.step(np.array([1.0, 0.0, 0.0, dz, 0.0]))


def bottom_offset(env):
    """Where the gripper really ends after `descend` minus where it was sent, (x, y) metres:
    BulletArm's IK leaves it a few millimetres short. Measured with the block out of the way."""
    env.reset()
    block = env.objects[0].object_id
    pb.resetBasePositionAndOrientation(block, [0.55, 0.12, 0.025], [0.0, 0.0, 0.0, 1.0])
    descend(env)
    ee = pb.getLinkState(env.robot.id, env.robot.end_effector_index)[0]
    return ee[0] - 0.45, ee[1]


def lifts(env, at, dx, dy, yaw):
    """Places the block at `at` + (dx, dy) with yaw `yaw`, grasps it from the home pose."""
    env.reset()
    block = env.objects[0].object_id
    pose = pb.getQuaternionFromEuler([0.0, 0.0, yaw])
    pb.resetBasePositionAndOrientation(block, [at[0] + dx, at[1] + dy, 0.025], pose)
    for _ in range(240):
        pb.stepSimulation()
    descend(env)
    # Actions are physical: open ratio, dx, dy, dz (m), dyaw (rad).
    env.step(np.array([0.0, 0.0, 0.0, 0.0, 0.0]))
    for _ in range(4):
        _, reward, _ = env.step(np.array([0.0, 0.0, 0.0, 0.05, 0.0]))
        if reward > 0:
            return True
    return False


def main():
    paths = [a for a in sys.argv[1:] if not a.startswith("--")]
    sys.path.insert(0, paths[0] if paths else "/tmp/bulletarm")
    from helping_hands_rl_envs import env_factory

    env = env_factory.createSingleProcessEnv("close_loop_block_picking", CONFIG).env
    # Offsets are from where the gripper really grasps, as in our grid (and as the agent sees
    # it: the observation is centred on the gripper), unless --commanded.
    lag = (0.0, 0.0) if "--commanded" in sys.argv else bottom_offset(env)
    at = (0.45 + lag[0], lag[1])
    print(f"offsets from ({at[0]:.4f}, {at[1]:.4f}): the gripper's bottom position "
          f"{'as commanded' if lag == (0.0, 0.0) else 'as measured'}")
    total = 0
    for yaw_deg in YAWS_DEG:
        print(f"yaw error {yaw_deg}°: rows = offset along y (cm), columns = along x")
        print("      " + "".join(f"{x * 100:5.1f}" for x in OFFSETS_M))
        for dy in OFFSETS_M:
            cells = [lifts(env, at, dx, dy, np.radians(yaw_deg)) for dx in OFFSETS_M]
            total += sum(cells)
            print(f"{dy * 100:5.1f} " + "".join("    #" if c else "    ." for c in cells), flush=True)
        print()
    print(f"lifted {total} of {len(YAWS_DEG) * len(OFFSETS_M) ** 2}")


if __name__ == "__main__":
    main()
