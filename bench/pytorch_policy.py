#!/usr/bin/env python3
"""Reference PyTorch implementation of dexloop's Step 2 policy (`dexloop policy train`): the same
prefix encoder and action expert, the same tensor names as `policy.safetensors` (burn's [in, out]
layout: a Linear's weight is stored transposed), for two jobs:

  check  load a policy folder and the reference chunk of `dexloop policy bench --reference FILE`,
         recompute the prefix and the 10 Euler steps from the same inputs and noise, and report
         the largest difference (exit 1 above --tolerance);
  bench  time one training update at batch 64 (forward, flow-matching loss, backward, global-norm
         clip, AdamW, EMA) with a fixed thread count, to compare with `dexloop policy bench`.

Not run by CI (PyTorch is not a dependency of the crate). Usage:
  python3 bench/pytorch_policy.py check --model DIR --reference FILE [--tolerance 1e-3]
  python3 bench/pytorch_policy.py bench --model DIR --threads 2 [--decoder-d-model 64 --decoder-layers 2]
"""
import argparse
import json
import math
import sys
import time

import torch
import torch.nn.functional as F
from safetensors.torch import load_file

EPS = 1e-5


def dense(p, name, x):
    return x @ p[name + ".weight"] + p[name + ".bias"]


def norm(p, name, x):
    return F.layer_norm(x, x.shape[-1:], p[name + ".gamma"], p[name + ".beta"], EPS)


def attend(p, name, x, keys_in, heads):
    """Queries from x, keys and values from keys_in (which ends with x), then the block's MLP."""
    b, t, d = x.shape
    k_len = keys_in.shape[1]
    qkv = dense(p, name + ".qkv", norm(p, name + ".norm1", keys_in)).reshape(b, k_len, 3 * heads, d // heads).transpose(1, 2)
    q = qkv[:, :heads, k_len - t:]
    k, v = qkv[:, heads:2 * heads], qkv[:, 2 * heads:]
    ctx = F.scaled_dot_product_attention(q, k, v).transpose(1, 2).reshape(b, t, d)
    x = x + dense(p, name + ".out", ctx)
    return x + dense(p, name + ".fc2", F.gelu(dense(p, name + ".fc1", norm(p, name + ".norm2", x))))


def blocks(p, prefix):
    n = 0
    while f"{prefix}.{n}.qkv.weight" in p:
        n += 1
    return [f"{prefix}.{i}" for i in range(n)]


def prefix_features(p, arch, patches, state, prompt):
    images = dense(p, "patch_in", patches) + p["image_pos"][None]
    s = dense(p, "state_in", state)[:, None]
    words = prompt @ p["prompt_table"][None] + p["prompt_pos"][None]
    h = norm(p, "prefix_embed_norm", torch.cat([images, s, words], dim=1))
    for name in blocks(p, "prefix_blocks"):
        h = attend(p, name, h, h, arch["heads"])
    return norm(p, "prefix_norm", h)


def time_features(t, d):
    half = d // 2
    out = torch.zeros(t.shape[0], d, dtype=torch.float64)
    for i in range(half):
        freq = 1000.0 ** (i / max(half, 1))
        out[:, 2 * i] = torch.sin(t.double() * freq)
        out[:, 2 * i + 1] = torch.cos(t.double() * freq)
    return out.float()


def velocity(p, arch, prefix, x_t, t):
    context = dense(p, "context_in", prefix)
    tf = dense(p, "time_hidden", F.gelu(dense(p, "time_in", time_features(t, arch["d_model"]))))[:, None]
    h = dense(p, "action_in", x_t) + p["action_pos"][None] + tf
    for name in blocks(p, "expert_blocks"):
        h = attend(p, name, h, torch.cat([context, h], dim=1), arch["heads"])
    return dense(p, "action_out", norm(p, "expert_norm", h))


def load(model):
    card = json.load(open(f"{model}/card.json"))
    return card, load_file(f"{model}/{card['weights_file']}")


def check(args):
    card, p = load(args.model)
    arch = card["architecture"]
    ref = json.load(open(args.reference))
    f = lambda k, shape: torch.tensor(ref[k], dtype=torch.float32).reshape(shape)
    m, pd = len(arch["cameras"]) * (arch["image_size"] // arch["patch"]) ** 2, arch["patch"] ** 2 * 3
    h, a = arch["horizon"], arch["action_dim"]
    with torch.no_grad():
        prefix = prefix_features(p, arch, f("patches", (1, m, pd)), f("state", (1, 54)),
                                 f("prompt", (1, arch["prompt_tokens"], arch["prompt_vocab"])))
        x = f("noise", (1, h, a))
        steps = ref["euler_steps"]
        dt = torch.tensor(1.0 / steps, dtype=torch.float32)
        for k in range(steps):
            t = (1.0 - k * dt).reshape(1)
            x = x - dt * velocity(p, arch, prefix, x, t)
    diff = (x - f("chunk", (1, h, a))).abs().max().item()
    print(json.dumps({"max_abs_diff": diff, "tolerance": args.tolerance, "values": h * a}))
    sys.exit(0 if diff <= args.tolerance else 1)


def bench(args):
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    card, p = load(args.model)
    arch, cfg = card["architecture"], card["training"]["config"]
    params = {k: v.clone().requires_grad_(True) for k, v in p.items()}
    ema = {k: v.detach().clone() for k, v in p.items()}
    opt = torch.optim.AdamW(params.values(), lr=1e-4, betas=(cfg["adam_beta1"], cfg["adam_beta2"]),
                            eps=cfg["adam_epsilon"], weight_decay=cfg["weight_decay"])
    b, h, a = cfg["batch_size"], arch["horizon"], arch["action_dim"]
    m, pd = len(arch["cameras"]) * (arch["image_size"] // arch["patch"]) ** 2, arch["patch"] ** 2 * 3
    patches, state = torch.randn(b, m, pd), torch.randn(b, 54)
    prompt = torch.zeros(b, arch["prompt_tokens"], arch["prompt_vocab"])
    prompt[..., 0] = 1.0
    x_t, u, t = torch.randn(b, h, a), torch.randn(b, h, a), torch.rand(b)
    decoder = None
    if args.decoder_d_model:
        sys.path.insert(0, __file__.rsplit("/", 1)[0])
        from pytorch_codec import HandNet
        decoder = [HandNet(9, 20, horizon=h, d=args.decoder_d_model, layers=args.decoder_layers, heads=4, ratio=2).requires_grad_(False)
                   for _ in range(2)]
        hand_q0, hand_a = torch.randn(b, 20), torch.randn(b, h, 20)

    def step():
        prefix = prefix_features(params, arch, patches, state, prompt)
        v = velocity(params, arch, prefix, x_t, t)
        loss = ((v - u) ** 2).sum(-1).mean()
        if decoder is not None:
            z_hat = x_t - v * t[:, None, None]
            for i, lat in enumerate((slice(7, 16), slice(23, 32))):
                loss = loss + 0.75 * ((decoder[i](z_hat[..., lat], hand_q0) - hand_a) ** 2).sum(-1).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params.values(), 1.0)
        opt.step()
        with torch.no_grad():
            for k, v_ in params.items():
                ema[k].lerp_(v_, 1.0 - cfg["ema_decay"])

    step()
    times, start = [], time.perf_counter()
    while len(times) < 5 or time.perf_counter() - start < 3.0:
        t0 = time.perf_counter()
        step()
        times.append(time.perf_counter() - t0)
    times.sort()
    print(json.dumps({"torch": torch.__version__, "threads": args.threads, "batch_size": b,
                      "decoded_term": decoder is not None,
                      "train_step": {"median_ms": 1e3 * times[len(times) // 2], "min_ms": 1e3 * times[0], "iters": len(times)}}))


def main():
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("check")
    c.add_argument("--model", required=True)
    c.add_argument("--reference", required=True)
    c.add_argument("--tolerance", type=float, default=1e-3)
    bn = sub.add_parser("bench")
    bn.add_argument("--model", required=True)
    bn.add_argument("--threads", type=int, default=2)
    bn.add_argument("--decoder-d-model", type=int, default=0)
    bn.add_argument("--decoder-layers", type=int, default=2)
    args = ap.parse_args()
    check(args) if args.cmd == "check" else bench(args)


if __name__ == "__main__":
    main()
