"""The reference's own Equivariant SAC (pointW/equi_rl with BulletArm) on this machine's
Python, for the same task, width and budget as one of our runs: what its code reaches where
ours falls short. It runs equi_rl's scripts/main.py unchanged and prints, after each of its
greedy evaluations, how many episodes succeeded (main.py itself logs only the mean discounted
return).

Setup (read-only use of the reference, nothing of it is copied into this repository):
    git clone --recursive https://github.com/pointW/equi_rl /tmp/equi_rl
    git -C /tmp/equi_rl checkout 59415ae && git -C /tmp/equi_rl submodule update
    # BulletArm is its submodule helping_hands_rl_envs, at the commit it pins (0e8fe1cd)
    python3 -m venv /tmp/bulletarm-venv
    /tmp/bulletarm-venv/bin/pip install pybullet numpy scipy scikit-image matplotlib \
        attrdict GitPython tqdm dill more_itertools opencv-python-headless e2cnn==0.2.3 torch
    /tmp/bulletarm-venv/bin/python tests/examples/reference_equi_sac.py --patch-e2cnn
Run (the equi_rl README's "Equivariant SAC with Group D4" command at our CPU width, n_hidden
16, on the CPU, one thread, a 50-episode greedy evaluation every 1000 SGD steps):
    OMP_NUM_THREADS=1 /tmp/bulletarm-venv/bin/python tests/examples/reference_equi_sac.py \
        /tmp/equi_rl close_loop_block_pushing 2000 1
Optional fifth and sixth arguments: the SGD steps between evaluations and their episodes.
The task names are BulletArm's: close_loop_block_picking, close_loop_block_pushing,
close_loop_clutter_picking, close_loop_block_in_bowl.
"""
import collections
import collections.abc
import os
import pathlib
import runpy
import sys

# e2cnn 0.2.3 predates numpy 2 and torch 2's boolean masks: the edits that make it run.
E2CNN_EDITS = [
    ("kernels/irreps_basis.py", ".tostring()", ".tobytes()"),
    ("kernels/utils.py", "np.array(k, copy=False)", "np.asarray(k)"),
    ("kernels/utils.py", "np.array(s, copy=False)", "np.asarray(s)"),
    ("kernels/utils.py", "np.array(gamma, copy=False)", "np.asarray(gamma)"),
    ("nn/modules/r2_conv/basisexpansion_singleblock.py",
     "full_mask[mask] = norms.to(torch.uint8)", "full_mask[mask.bool()] = norms.to(full_mask.dtype)"),
]
# Names numpy 2 removed that BulletArm still calls.
NUMPY_ALIASES = {"round_": "round", "product": "prod", "alltrue": "all", "sometrue": "any",
                 "cumproduct": "cumprod", "float_": "float64", "complex_": "complex128"}


def patch_e2cnn():
    import importlib.util
    root = pathlib.Path(importlib.util.find_spec("e2cnn").origin).parent
    for rel, old, new in E2CNN_EDITS:
        path = root / rel
        text = path.read_text()
        if old in text:
            path.write_text(text.replace(old, new))
            print(f"patched {path}: {old} -> {new}")


def add_compat_shims():
    # attrdict (imported by BulletArm) predates Python 3.10's removal of these aliases.
    for name in ("Mapping", "MutableMapping", "Sequence"):
        setattr(collections, name, getattr(collections.abc, name))
    import numpy as np
    for old, new in NUMPY_ALIASES.items():
        if old not in np.__dict__:
            setattr(np, old, getattr(np, new))
    import torch
    if not torch.cuda.is_available():
        # main.py's final checkpoint saves the CUDA generator's state unconditionally.
        torch.cuda.get_rng_state = torch.get_rng_state


def count_greedy_successes(episodes_per_eval):
    """main.py's train() makes two EnvWrappers: the training envs (the planner's episodes and
    the training steps), then the evaluation envs, whose every reset starts one greedy
    evaluation. Count the episodes the evaluation envs finish and their successes (reward 1)."""
    from utils.env_wrapper import EnvWrapper
    init, reset, step = EnvWrapper.__init__, EnvWrapper.reset, EnvWrapper.step
    made = []
    tally = {"episodes": 0, "successes": 0}

    def counted_init(self, *args, **kwargs):
        init(self, *args, **kwargs)
        made.append(self)

    def evaluating(self):
        return len(made) == 2 and self is made[1]

    def counted_reset(self):
        if evaluating(self):
            tally.update(episodes=0, successes=0)
        return reset(self)

    def counted_step(self, actions, auto_reset=False):
        states, obs, rewards, dones = step(self, actions, auto_reset)
        if evaluating(self):
            for r, d in zip(rewards.reshape(-1).tolist(), dones.reshape(-1).tolist()):
                if d and tally["episodes"] < episodes_per_eval:
                    tally["episodes"] += 1
                    tally["successes"] += int(r > 0)
                    if tally["episodes"] == episodes_per_eval:
                        print(f"GREEDY {tally['successes']}/{episodes_per_eval}", flush=True)
        return states, obs, rewards, dones

    EnvWrapper.__init__, EnvWrapper.reset, EnvWrapper.step = counted_init, counted_reset, counted_step


def main():
    if sys.argv[1:] == ["--patch-e2cnn"]:
        patch_e2cnn()
        return
    if len(sys.argv) not in (5, 6, 7):
        sys.exit(__doc__)
    equi_rl, env, steps, seed = sys.argv[1:5]
    eval_every = sys.argv[5] if len(sys.argv) > 5 else "1000"
    episodes = int(sys.argv[6]) if len(sys.argv) > 6 else 50
    equi_rl = pathlib.Path(equi_rl).resolve()
    if not (equi_rl / "helping_hands_rl_envs" / "env_factory.py").exists():
        sys.exit(f"{equi_rl}/helping_hands_rl_envs has no BulletArm: "
                 f"git -C {equi_rl} submodule update --init")
    sys.path[:0] = [str(equi_rl / "scripts"), str(equi_rl)]
    add_compat_shims()
    sys.argv = ["main.py", f"--env={env}", "--num_processes=1", "--num_eval_processes=1",
                "--robot=panda", "--workspace_size=0.3", "--view_type=render_center",
                "--transparent_bin=f", f"--max_train_step={steps}", "--max_episode_steps=50",
                "--planner_episode=20", "--dpos=0.05", "--drot_n=4", "--alg=sac",
                "--model=equi_both_d", "--equi_n=4", "--n_hidden=16", "--batch_size=64",
                "--buffer=aug", "--lr=1e-3", "--gamma=0.99", f"--eval_freq={eval_every}",
                f"--num_eval_episodes={episodes}", "--device_name=cpu", f"--seed={seed}",
                "--no_bar", f"--log_pre={os.getcwd()}/reference_runs/{env}_s{seed}"]
    os.chdir(equi_rl / "scripts")
    count_greedy_successes(episodes)
    runpy.run_path(str(equi_rl / "scripts" / "main.py"), run_name="__main__")


if __name__ == "__main__":
    main()
