#!/usr/bin/env python3
"""Reference PyTorch implementation of dexloop's residual-RL networks and TD3 step (src/rl/nets.rs,
src/rl/update.rs: same widths, same losses, Adam), to compare with `cargo bench --bench rl` on the
CPU with the same thread count.

Times one full joint-phase TD3 step at batch 128 (twin-critic regression on the clipped double-Q
target, actor loss through Q1 with the residual and smoothness penalties, Polyak updates of the
three target nets) and reports it per step and per 200 steps (the updates after one episode),
plus actor inference for one chunk (batch 1).

Not run by CI (PyTorch is not a dependency of the crate). Usage:
  python3 bench/pytorch_rl.py --threads 2 [--steps 50] [--json]
"""
import argparse
import copy
import json
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

TOKEN, STATE, WIDTH, H, C, HIDDEN = 2048, 54, 32, 32, 25, 256
BOUND_ARM, BOUND_HAND = 0.002, 0.10
BETA_Q, BETA_DZ, BETA_S = 0.5, 3.0, 0.5
GAMMA_C, TAU = 0.99 ** 25, 5e-3
FAILURE_REWARD = -1.0


class Trunk(nn.Module):
    def __init__(self):
        super().__init__()
        self.token = nn.Linear(TOKEN, HIDDEN)
        self.state = nn.Linear(STATE, HIDDEN)
        self.chunk = nn.Linear(C * WIDTH, HIDDEN)
        self.fc1 = nn.Linear(3 * HIDDEN, HIDDEN)
        self.norm1 = nn.LayerNorm(HIDDEN)
        self.fc2 = nn.Linear(HIDDEN, HIDDEN)
        self.norm2 = nn.LayerNorm(HIDDEN)

    def forward(self, t, q, c):
        x = torch.cat([self.token(t), self.state(q), self.chunk(c)], dim=1)
        x = F.silu(self.norm1(self.fc1(x)))
        return F.silu(self.norm2(self.fc2(x)))


class Actor(nn.Module):
    def __init__(self):
        super().__init__()
        self.trunk = Trunk()
        self.head = nn.Linear(HIDDEN, C * WIDTH)
        nn.init.zeros_(self.head.weight)
        nn.init.zeros_(self.head.bias)

    def forward(self, t, q, c):
        return self.head(self.trunk(t, q, c))


class Critic(nn.Module):
    def __init__(self):
        super().__init__()
        self.trunk = Trunk()
        self.head = nn.Linear(HIDDEN, 1)

    def forward(self, t, q, a):
        # The value within the reachable returns [FAILURE_REWARD, 0] (src/rl/td3.rs, ValueRange).
        return FAILURE_REWARD * (1.0 - torch.sigmoid(self.head(self.trunk(t, q, a))))


is_hand = torch.zeros(WIDTH, dtype=torch.bool)
is_hand[7:16] = True
is_hand[23:32] = True
bounds = torch.where(is_hand, BOUND_HAND, BOUND_ARM).repeat(C)
accumulate = torch.zeros(C, H)
for j in range(C):
    accumulate[j, j:] = 1.0


def residual(pre):
    b = pre.shape[0]
    corr = (torch.tanh(pre) * bounds).reshape(b, C, WIDTH)
    arm = torch.einsum("bcw,ch->bhw", corr, accumulate)
    hand = torch.cat([corr, torch.zeros(b, H - C, WIDTH)], dim=1)
    return torch.where(is_hand, hand, arm)


def executed(chunk):
    return chunk[:, :C].reshape(chunk.shape[0], C * WIDTH)


def polyak(target, online):
    with torch.no_grad():
        for t, o in zip(target.parameters(), online.parameters()):
            t.mul_(1 - TAU).add_(o, alpha=TAU)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    actor, q1, q2 = Actor(), Critic(), Critic()
    actor_t, q1_t, q2_t = copy.deepcopy(actor), copy.deepcopy(q1), copy.deepcopy(q2)
    actor_opt = torch.optim.Adam(actor.parameters(), lr=1e-4, eps=1e-8)
    critic_opt = torch.optim.Adam(list(q1.parameters()) + list(q2.parameters()), lr=5e-5, eps=1e-8)
    b = 128
    tok, st, ref, dz = torch.randn(b, TOKEN), torch.randn(b, STATE), torch.randn(b, H, WIDTH), 0.01 * torch.randn(b, H, WIDTH)
    ntok, nst, nref = torch.randn(b, TOKEN), torch.randn(b, STATE), torch.randn(b, H, WIDTH)
    reward, done = -(torch.rand(b, 1) < 0.1).float(), (torch.rand(b, 1) < 0.1).float()
    keep = (torch.rand(b, 1) < 0.5).float()

    def step():
        with torch.no_grad():
            na = executed(nref + residual(actor_t(ntok, nst, executed(nref))))
            y = reward + (1 - done) * GAMMA_C * torch.min(q1_t(ntok, nst, na), q2_t(ntok, nst, na))
        a = executed(ref + dz)
        critic_loss = F.mse_loss(q1(tok, st, a), y) + F.mse_loss(q2(tok, st, a), y)
        critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        critic_opt.step()
        d = residual(actor(tok, st, executed(ref) * keep))
        z = ref + d
        second = z[:, 2:] - 2 * z[:, 1:-1] + z[:, :-2]
        loss = (-BETA_Q * q1(tok, st, executed(z)).mean()
                + BETA_DZ * d.pow(2).sum(dim=(1, 2)).mean()
                + BETA_S * (second.pow(2).sum(dim=(1, 2)) / (H - 2)).mean())
        actor_opt.zero_grad(set_to_none=True)
        loss.backward()
        actor_opt.step()
        polyak(q1_t, q1)
        polyak(q2_t, q2)
        polyak(actor_t, actor)

    for _ in range(5):
        step()
    t0 = time.perf_counter()
    for _ in range(args.steps):
        step()
    step_ms = (time.perf_counter() - t0) / args.steps * 1e3

    one = (torch.randn(1, TOKEN), torch.randn(1, STATE), torch.randn(1, C * WIDTH))
    with torch.no_grad():
        for _ in range(50):
            actor(*one)
        n = 500
        t0 = time.perf_counter()
        for _ in range(n):
            actor(*one)
        infer_ms = (time.perf_counter() - t0) / n * 1e3
    result = {
        "torch": torch.__version__,
        "threads": args.threads,
        "td3_step_b128_ms": step_ms,
        "td3_200_steps_s": step_ms * 200 / 1e3,
        "actor_chunk_b1_ms": infer_ms,
        "actor_params": sum(p.numel() for p in actor.parameters()),
        "critic_params": sum(p.numel() for p in q1.parameters()),
    }
    if args.json:
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k}: {v:.3f}" if isinstance(v, float) else f"{k}: {v}")


if __name__ == "__main__":
    main()
