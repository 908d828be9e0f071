"""The reference's e2cnn critic on the critic_fit problem, for comparison with ours.

`critic_fit --dump PATH` writes Block Picking observations and block offsets; this fits the
e2cnn `EquivariantSACCriticDihedral` (built as in equi/examples/e2cnn_bench.py) to the same
targets with the same loss, batch and Adam, and prints the same table. With --init it prints
instead the fresh actor's and critic's output sizes on those observations (`init_scale`).

    target/release/examples/critic_fit --steps 0 --dump /tmp/cf
    /tmp/e2cnn-venv/bin/python tests/examples/e2cnn_critic_fit.py /tmp/cf --target land --seed 0

The venv is the one equi/examples/e2cnn_bench.py describes.
"""
import argparse
import importlib.util
import pathlib

import numpy as np
import torch
from e2cnn import gspaces

here = pathlib.Path(__file__).resolve().parent
spec = importlib.util.spec_from_file_location("bench", here / "../../equi/examples/e2cnn_bench.py")
bench = importlib.util.module_from_spec(spec)
spec.loader.exec_module(bench)

ap = argparse.ArgumentParser()
ap.add_argument("dump")
ap.add_argument("--target", default="land", choices=["land", "offset", "action"])
ap.add_argument("--steps", type=int, default=200)
ap.add_argument("--seed", type=int, default=0)
ap.add_argument("--n-hidden", type=int, default=16)
ap.add_argument("--init", action="store_true")
args = ap.parse_args()
torch.set_num_threads(2)
torch.manual_seed(args.seed)
x = torch.from_numpy(np.fromfile(args.dump + ".obs", dtype="<f4").reshape(-1, 2, 128, 128))
off = torch.from_numpy(np.fromfile(args.dump + ".off", dtype="<f4").reshape(-1, 2))
d4 = gspaces.FlipRot2dOnR2(4)
critic = bench.Critic(d4, args.n_hidden)
rms = lambda t: t.square().mean().sqrt().item()

if args.init:
    actor = bench.Actor(d4, args.n_hidden)
    with torch.no_grad():
        mean, log_std = actor(x)
        _, logp = actor.sample(x)
        q1, _ = critic(x, torch.rand(x.shape[0], 5) * 2 - 1)
    print(f"e2cnn n_hidden {args.n_hidden}: rms(mean) {rms(mean):.4f}  rms(log_std) {rms(log_std):.4f}  "
          f"entropy {-logp.mean().item():.3f}  rms(Q) {rms(q1):.4f}")
    raise SystemExit

n = x.shape[0] // 2


def target(idx, a):
    if args.target == "offset":
        return off[idx].square().sum(1, keepdim=True).sqrt() / 0.1
    if args.target == "action":
        return a[:, 1:3].square().sum(1, keepdim=True) * 0.5
    land = a[:, 1:3] * 0.05
    return 1 - (off[idx] - land).square().sum(1, keepdim=True).sqrt() / 0.1


def evaluate(first):
    idx = torch.arange(first, first + n)
    a = torch.rand(n, 5) * 2 - 1
    y = target(idx, a)
    with torch.no_grad():
        q1, _ = critic(x[idx], a)
    err = (q1 - y).square().mean().item()
    return err, 1 - err / y.var().item()


opt = torch.optim.Adam(critic.parameters(), lr=1e-3)
for step in range(args.steps + 1):
    if step % 50 == 0:
        (tr, r2tr), (te, r2te) = evaluate(0), evaluate(n)
        print(f"step {step:4}: train mse {tr:.4f} (R² {r2tr:+.2f})  held-out mse {te:.4f} (R² {r2te:+.2f})",
              flush=True)
    idx = torch.randint(0, n, (64,))
    a = torch.rand(64, 5) * 2 - 1
    y = target(idx, a)
    q1, q2 = critic(x[idx], a)
    loss = torch.nn.functional.mse_loss(q1, y) + torch.nn.functional.mse_loss(q2, y)
    opt.zero_grad()
    loss.backward()
    opt.step()
