"""The D4, n_hidden 64 Equivariant SAC actor and critic built in e2cnn, timed like equi_bench.

What it builds is the reference's `EquivariantSACActorDihedral` / `EquivariantSACCriticDihedral`
(docs/REFERENCE.md §1.2-1.4), written here from that description. It times, on the same inputs
and with the same protocol as `examples/equi_bench.rs` (one warm-up, then the minimum of
round-robin repetitions):

- actor forward+backward at batch 64 on 2x128x128 (a reparameterised sample, then
  backward of mean(log pi) + mean(action)),
- critic forward+backward at batch 64 (backward of mean(Q1 + Q2)),
- greedy actor inference at batch 1: in train mode, as the reference acts (the filter is
  expanded on every call), in eval mode (e2cnn caches the expanded filter) and exported to
  plain torch.nn modules.

With --ours BINARY it then runs our bench (the equi_bench example, built in release) right
after, on the same machine and thread count, and prints the ratios e2cnn / equi.

Set-up, in a throwaway venv (not part of the workspace). The Python torch module needs the
full CUDA wheel set even on a CPU (~2.7 GB). e2cnn 0.2.3 (2023) needs numpy < 2, and one
line of it indexes with a uint8 mask, which torch 2.x refuses: the sed makes that mask bool
(the same selection).

    python3 -m venv /tmp/e2cnn-venv
    /tmp/e2cnn-venv/bin/pip install torch==2.11.0 'numpy<2' scipy sympy e2cnn==0.2.3
    sed -i 's/mask.astype(np.uint8)/mask.astype(bool)/; s/norms.to(torch.uint8)/norms/' \
        /tmp/e2cnn-venv/lib/python3.11/site-packages/e2cnn/nn/modules/r2_conv/basisexpansion_singleblock.py
    cargo build -p equi --release --example equi_bench
    /tmp/e2cnn-venv/bin/python equi/examples/e2cnn_bench.py --threads 2 \
        --ours target/release/examples/equi_bench
"""

import argparse
import math
import re
import subprocess
import time

import torch
from e2cnn import gspaces
from e2cnn import nn as enn

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0


def encoder(group, n_out):
    """EquivariantEncoder128Dihedral: 2 trivial fields on 128x128 -> n_out regular on 1x1."""
    reg = group.regular_repr
    layers = []
    in_type = enn.FieldType(group, 2 * [group.trivial_repr])
    # (fields, padding, pool after) of the seven layers, docs/REFERENCE.md §1.2.
    for fields, pad, pool in [
        (n_out // 8, 1, True),
        (n_out // 4, 1, True),
        (n_out // 2, 1, True),
        (n_out, 1, True),
        (n_out * 2, 1, False),
        (n_out, 0, True),
        (n_out, 0, False),
    ]:
        out_type = enn.FieldType(group, fields * [reg])
        layers.append(enn.R2Conv(in_type, out_type, kernel_size=3, padding=pad, initialize=True))
        layers.append(enn.ReLU(out_type, inplace=True))
        if pool:
            layers.append(enn.PointwiseMaxPool(out_type, 2))
        in_type = out_type
    return enn.SequentialModule(*layers)


class Actor(torch.nn.Module):
    """Encoder, then a 1x1 R2Conv to 1 irrep(1,1) (dx, dy) and 8 trivial fields."""

    def __init__(self, group, n_hidden):
        super().__init__()
        self.group = group
        self.in_type = enn.FieldType(group, 2 * [group.trivial_repr])
        out = enn.FieldType(group, [group.irrep(1, 1)] + 8 * [group.trivial_repr])
        hidden = enn.FieldType(group, n_hidden * [group.regular_repr])
        self.conv = enn.SequentialModule(
            encoder(group, n_hidden), enn.R2Conv(hidden, out, kernel_size=1, initialize=True)
        )

    def forward(self, obs):
        if isinstance(self.conv, enn.EquivariantModule):
            out = self.conv(enn.GeometricTensor(obs, self.in_type)).tensor
        else:  # exported to plain torch.nn modules, which take and give plain tensors
            out = self.conv(obs)
        out = out.reshape(obs.shape[0], -1)
        dxy, inv = out[:, 0:2], out[:, 2:5]
        mean = torch.cat((inv[:, 0:1], dxy, inv[:, 1:]), dim=1)
        return mean, out[:, 5:].clamp(LOG_STD_MIN, LOG_STD_MAX)

    def sample(self, obs):
        mean, log_std = self.forward(obs)
        std = log_std.exp()
        noise = torch.randn_like(mean)
        u = mean + std * noise
        action = torch.tanh(u)
        log_normal = -0.5 * noise.square() - log_std - 0.5 * math.log(2 * math.pi)
        log_prob = (log_normal - torch.log(1 - action.square() + 1e-6)).sum(1, keepdim=True)
        return action, log_prob


class Critic(torch.nn.Module):
    """One encoder; [n_hidden regular | p, dz, dtheta | (dx, dy)] into two invariant Q heads."""

    def __init__(self, group, n_hidden):
        super().__init__()
        self.group = group
        self.in_type = enn.FieldType(group, 2 * [group.trivial_repr])
        self.img_conv = encoder(group, n_hidden)
        reg, triv = group.regular_repr, group.trivial_repr
        self.joint_type = enn.FieldType(
            group, n_hidden * [reg] + 3 * [triv] + [group.irrep(1, 1)]
        )
        hidden = enn.FieldType(group, n_hidden * [reg])

        def head():
            return enn.SequentialModule(
                enn.R2Conv(self.joint_type, hidden, kernel_size=1, initialize=True),
                enn.ReLU(hidden, inplace=True),
                enn.GroupPooling(hidden),
                enn.R2Conv(
                    enn.FieldType(group, n_hidden * [triv]),
                    enn.FieldType(group, [triv]),
                    kernel_size=1,
                    initialize=True,
                ),
            )

        self.critic_1 = head()
        self.critic_2 = head()

    def forward(self, obs, act):
        b = obs.shape[0]
        h = self.img_conv(enn.GeometricTensor(obs, self.in_type)).tensor
        inv = torch.cat((act[:, 0:1], act[:, 3:]), dim=1).reshape(b, 3, 1, 1)
        dxy = act[:, 1:3].reshape(b, 2, 1, 1)
        joint = enn.GeometricTensor(torch.cat((h, inv, dxy), dim=1), self.joint_type)
        return (
            self.critic_1(joint).tensor.reshape(b, 1),
            self.critic_2(joint).tensor.reshape(b, 1),
        )


def obs(batch):
    depth = torch.rand(batch, 1, 128, 128) * 0.3
    return torch.cat((depth, torch.zeros(batch, 1, 128, 128)), dim=1)


def ms(f):
    start = time.perf_counter()
    f()
    return (time.perf_counter() - start) * 1e3


def bench_e2cnn(args):
    torch.manual_seed(0)
    d4 = gspaces.FlipRot2dOnR2(4)
    actor, critic = Actor(d4, args.n_hidden), Critic(d4, args.n_hidden)
    n_actor = sum(p.numel() for p in actor.parameters())
    n_critic = sum(p.numel() for p in critic.parameters())
    print(f"e2cnn D4/{args.n_hidden}: {n_actor} / {n_critic} parameters (actor / critic)")
    s, s1 = obs(args.batch), obs(1)
    a = torch.rand(args.batch, 5) * 2 - 1

    def actor_step():
        action, log_prob = actor.sample(s)
        (log_prob.mean() + action.mean()).backward()

    def critic_step():
        q1, q2 = critic(s, a)
        (q1 + q2).mean().backward()

    def infer(net):
        def run():
            with torch.no_grad():
                torch.tanh(net(s1)[0])

        run()  # eval mode expands and caches its filters here
        return min(ms(run) for _ in range(args.infer_reps))

    best = {"actor": math.inf, "critic": math.inf, "infer_train": math.inf}
    best.update(infer_eval=math.inf, infer_export=math.inf)
    for rep in range(args.reps + 1):
        actor.train()
        t = {"actor": ms(actor_step), "critic": ms(critic_step), "infer_train": infer(actor)}
        actor.eval()
        t["infer_eval"] = infer(actor)
        exported = Actor(d4, args.n_hidden)
        exported.load_state_dict(actor.state_dict())
        exported.conv = exported.conv.export().eval()
        t["infer_export"] = infer(exported)
        if rep > 0:  # rep 0 is the warm-up
            best = {k: min(v, t[k]) for k, v in best.items()}
    # The exported network must act like the equivariant one.
    with torch.no_grad():
        gap = (exported(s1)[0] - actor(s1)[0]).abs().max().item()
    print(f"exported vs eval-mode actor: max |mean difference| {gap:.2e}")
    return best


def bench_ours(args):
    """Runs equi_bench for D4/64 and reads its table rows: mode -> (actor, critic, infer) ms."""
    cmd = [
        args.ours,
        "--only",
        f"D4/{args.n_hidden}",
        "--threads",
        str(args.threads),
        "--batch",
        str(args.batch),
        "--reps",
        str(args.reps),
        "--infer-reps",
        str(args.infer_reps),
        "--modes",
        args.modes,
    ]
    print("running:", " ".join(cmd), flush=True)
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    print(out)
    rows = {}
    for line in out.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) >= 6 and cells[0] == f"D4/{args.n_hidden}" and re.match(r"^[\d.]+$", cells[3]):
            rows[cells[2]] = tuple(float(c) for c in cells[3:6])
    return rows


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--threads", type=int, default=2, help="torch intra-op threads")
    p.add_argument("--reps", type=int, default=3, help="timed repetitions after one warm-up")
    p.add_argument("--infer-reps", type=int, default=20, help="batch-1 calls per round")
    p.add_argument("--batch", type=int, default=64, help="training batch size")
    p.add_argument("--n-hidden", type=int, default=64, help="encoder width")
    p.add_argument("--ours", help="path of the built equi_bench example, to compare against")
    p.add_argument("--modes", default="fp32,bf16-cl", help="equi_bench compute modes to run")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, batch {args.batch}")
    e = bench_e2cnn(args)
    step = e["actor"] + e["critic"]
    print("| network | actor fwd+bwd ms | critic fwd+bwd ms | step (sum) ms "
          "| infer b1 train / eval / export ms |")
    print("|---|---|---|---|---|")
    print(f"| e2cnn D4/{args.n_hidden} fp32 | {e['actor']:.0f} | {e['critic']:.0f} | {step:.0f} "
          f"| {e['infer_train']:.2f} / {e['infer_eval']:.2f} / {e['infer_export']:.2f} |")
    if not args.ours:
        return
    for mode, (actor_ms, critic_ms, infer_ms) in bench_ours(args).items():
        ours = actor_ms + critic_ms
        print(f"equi {mode}: step {ours:.0f} ms, e2cnn/equi step ratio {step / ours:.2f}; "
              f"infer {infer_ms:.2f} ms, e2cnn(eval)/equi {e['infer_eval'] / infer_ms:.2f}, "
              f"e2cnn(export)/equi {e['infer_export'] / infer_ms:.2f}, "
              f"e2cnn(train, as the reference acts)/equi {e['infer_train'] / infer_ms:.2f}")


if __name__ == "__main__":
    main()
