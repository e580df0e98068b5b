#!/usr/bin/env python3
"""Reference PyTorch implementation of dexloop's hand-action codec (same architecture, same tensor
names and layouts as `codec.safetensors`, see devices/PROTOCOLS.md), for two jobs:

  bench   time decode/encode (batch 1 and 64) and a training step (batch 256 and 4096) on the CPU
          with a fixed thread count, to compare with `cargo bench --bench codec`;
  export  write a model folder (codec.safetensors + unsealed card.json) that dexloop loads after
          `dexloop codec seal --model DIR`, optionally with reference outputs for a fixed input.

Not run by CI (PyTorch is not a dependency of the crate). Usage:
  python3 bench/pytorch_codec.py bench --threads 2 [--json]
  python3 bench/pytorch_codec.py export --out DIR [--d-model 128 --layers 3 ...] [--reference FILE]
"""
import argparse
import json
import math
import resource
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

HAND_DOF = 20


class Attention(nn.Module):
    def __init__(self, d, heads):
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(d, 3 * d)  # rows: q heads, then k heads, then v heads
        self.out = nn.Linear(d, d)

    def forward(self, x):
        b, t, d = x.shape
        h = self.heads
        qkv = self.qkv(x).reshape(b, t, 3 * h, d // h).transpose(1, 2)
        q, k, v = qkv[:, :h], qkv[:, h:2 * h], qkv[:, 2 * h:]
        ctx = F.scaled_dot_product_attention(q, k, v)  # bidirectional, no mask
        return self.out(ctx.transpose(1, 2).reshape(b, t, d))


class Mlp(nn.Module):
    def __init__(self, d, ratio):
        super().__init__()
        self.fc1 = nn.Linear(d, ratio * d)
        self.fc2 = nn.Linear(ratio * d, d)

    def forward(self, x):
        return self.fc2(F.gelu(self.fc1(x)))


class Block(nn.Module):
    def __init__(self, d, heads, ratio):
        super().__init__()
        self.norm1 = nn.LayerNorm(d)
        self.attn = Attention(d, heads)
        self.norm2 = nn.LayerNorm(d)
        self.mlp = Mlp(d, ratio)

    def forward(self, x):
        x = x + self.attn(self.norm1(x))
        return x + self.mlp(self.norm2(x))


class HandNet(nn.Module):
    """Tokens [q0, frame_1..frame_H]; learned temporal embedding of exactly H rows."""

    def __init__(self, in_dim, out_dim, horizon=32, d=128, layers=3, heads=4, ratio=2):
        super().__init__()
        self.frame_in = nn.Linear(in_dim, d)
        pos = torch.arange(horizon, dtype=torch.float64)[:, None]
        i = torch.arange(d // 2, dtype=torch.float64)[None, :]
        angle = pos / 10000.0 ** (2.0 * i / d)
        table = torch.stack([angle.sin(), angle.cos()], dim=-1).reshape(horizon, d)
        self.time_embed = nn.Parameter(table.float())
        self.cond_in = nn.Linear(HAND_DOF, d)
        self.cond_hidden = nn.Linear(d, d)
        self.embed_norm = nn.LayerNorm(d)
        self.blocks = nn.ModuleList([Block(d, heads, ratio) for _ in range(layers)])
        self.final_norm = nn.LayerNorm(d)
        self.head = nn.Linear(d, out_dim)

    def forward(self, x, cond):
        frames = self.frame_in(x) + self.time_embed[None]
        c = self.cond_hidden(F.gelu(self.cond_in(cond)))[:, None]
        h = self.embed_norm(torch.cat([c, frames], dim=1))
        for block in self.blocks:
            h = block(h)
        return self.head(self.final_norm(h)[:, 1:])


class HandVae(nn.Module):
    def __init__(self, latent=9, **kw):
        super().__init__()
        self.latent = latent
        self.encoder = HandNet(HAND_DOF, 2 * latent, **kw)
        self.decoder = HandNet(latent, HAND_DOF, **kw)

    def encode(self, a, q0):
        out = self.encoder(a, q0)
        return out[..., : self.latent], out[..., self.latent:]

    def decode(self, z, q0):
        return self.decoder(z, q0)


def codec_loss(model, a, q0, weights, lambdas=(1.0, 0.2, 0.05), tau=1.0, beta=0.0):
    mu, logvar = model.encode(a, q0)
    logvar = logvar.clamp(-12.0, 6.0)
    z = mu + torch.exp(0.5 * logvar) * torch.randn_like(mu)
    e = model.decode(z, q0) - a
    loss = 0.0
    for k, lam in enumerate(lambdas):
        if k > 0:
            e = e[:, 1:] - e[:, :-1]
        loss = loss + lam * (weights * F.huber_loss(e, torch.zeros_like(e), reduction="none", delta=tau)).mean()
    kl = 0.5 * (mu.square() + logvar.exp() - logvar - 1.0).mean() * mu.shape[-1]
    return loss + beta * kl


def timed(fn, min_seconds=1.0, min_iters=5):
    fn()  # warm-up
    times = []
    start = time.perf_counter()
    while len(times) < min_iters or time.perf_counter() - start < min_seconds:
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    times.sort()
    return {"median_ms": 1e3 * times[len(times) // 2], "min_ms": 1e3 * times[0], "iters": len(times)}


def bench(args):
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    h, latent = args.horizon, args.latent
    model = HandVae(latent=latent, horizon=h, d=args.d_model, layers=args.layers, heads=args.heads, ratio=args.mlp_ratio)
    n_enc = sum(p.numel() for p in model.encoder.parameters())
    n_dec = sum(p.numel() for p in model.decoder.parameters())
    results = {"torch": torch.__version__, "threads": args.threads, "encoder_params": n_enc, "decoder_params": n_dec}
    model.eval()
    with torch.inference_mode():
        for b in (1, 64):
            z = torch.randn(b, h, latent)
            a = torch.randn(b, h, HAND_DOF)
            q0 = torch.randn(b, HAND_DOF)
            results[f"decode_b{b}"] = timed(lambda: model.decode(z, q0))
            results[f"encode_b{b}"] = timed(lambda: model.encode(a, q0))
    model.train()
    weights = torch.tensor([1.0] * 12 + [0.5] * 8)
    opt = torch.optim.AdamW(model.parameters(), lr=3e-4, weight_decay=1e-4)
    for b in args.train_batches:
        a = torch.randn(b, h, HAND_DOF)
        q0 = torch.randn(b, HAND_DOF)

        def step():
            opt.zero_grad(set_to_none=True)
            codec_loss(model, a, q0, weights).backward()
            opt.step()

        results[f"train_step_b{b}"] = timed(step, min_seconds=3.0 if b < 1024 else 5.0, min_iters=3)
    results["peak_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    if args.json:
        print(json.dumps(results, indent=2))
    else:
        for k, v in results.items():
            print(f"{k:>20}: {v}")


def export(args):
    """Write codec.safetensors (both hands) and an unsealed card.json."""
    from safetensors.torch import save_file

    torch.manual_seed(args.seed)
    kw = dict(horizon=args.horizon, d=args.d_model, layers=args.layers, heads=args.heads, ratio=args.mlp_ratio)
    tensors = {}
    hands = []
    models = {}
    for side in ("left", "right"):
        m = HandVae(latent=args.latent, **kw)
        with torch.no_grad():
            # Perturb everything (layer norms included) so a layout mix-up cannot go unnoticed.
            for p in m.parameters():
                p.add_(args.perturb * torch.randn_like(p))
        models[side] = m
        for name, t in m.state_dict().items():
            tensors[f"{side}.{name}"] = t.contiguous().float()
        hands.append({
            "side": side,
            "standardization": {
                "action_mean": [0.0] * HAND_DOF, "action_std": [0.1] * HAND_DOF,
                "q0_mean": [0.5] * HAND_DOF, "q0_std": [0.3] * HAND_DOF,
            },
            "latent_envelope": [3.0] * args.latent,
            "val_mae_deg": [0.0] * HAND_DOF,
            "best_step": 0,
            "encoder_params": sum(p.numel() for p in m.encoder.parameters()),
            "decoder_params": sum(p.numel() for p in m.decoder.parameters()),
        })
    import os
    os.makedirs(args.out, exist_ok=True)
    save_file(tensors, os.path.join(args.out, "codec.safetensors"),
              metadata={"format": "dexloop-hand-codec/1", "sides": "left,right", "layout": "pytorch state_dict"})
    card = {
        "format": "dexloop-hand-codec/1",
        "architecture": {"hand_dof": HAND_DOF, "latent_dim": args.latent, "horizon": args.horizon,
                         "d_model": args.d_model, "layers": args.layers, "heads": args.heads,
                         "mlp_ratio": args.mlp_ratio},
        "hands": hands,
        "training": {"data_hash": "", "episodes_train": 0, "episodes_val": 0, "steps": 0, "batch_size": 0,
                     "pca_val_mae_deg": None, "trainer": f"bench/pytorch_codec.py (torch {torch.__version__})"},
        "weights_file": "codec.safetensors",
        "weights_sha256": "",
        "hash": "",
    }
    with open(os.path.join(args.out, "card.json"), "w") as f:
        json.dump(card, f, indent=2)
    if args.reference:
        # A fixed input and what this model decodes it to, in radians, for a cross-framework test.
        g = torch.Generator().manual_seed(1)
        q0 = 0.5 + 0.3 * torch.randn(1, HAND_DOF, generator=g)
        z = torch.randn(1, args.horizon, args.latent, generator=g)
        a = 0.1 * torch.randn(1, args.horizon, HAND_DOF, generator=g)
        ref = {"q0": q0[0].tolist(), "z": z[0].tolist(), "actions": a[0].tolist()}
        with torch.no_grad():
            for side, m in models.items():
                qn = (q0 - 0.5) / 0.3
                dec = m.decode(z, qn) * 0.1  # de-standardize: std 0.1, mean 0
                mu, _ = m.encode(a / 0.1, qn)
                ref[f"{side}_decoded"] = dec[0].tolist()
                ref[f"{side}_mu"] = mu[0].tolist()
        with open(args.reference, "w") as f:
            json.dump(ref, f)
    print(f"wrote {args.out}; run `dexloop codec seal --model {args.out}` before loading it")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    for name in ("bench", "export"):
        s = sub.add_parser(name)
        s.add_argument("--horizon", type=int, default=32)
        s.add_argument("--latent", type=int, default=9)
        s.add_argument("--d-model", type=int, default=128)
        s.add_argument("--layers", type=int, default=3)
        s.add_argument("--heads", type=int, default=4)
        s.add_argument("--mlp-ratio", type=int, default=2)
    b = sub.choices["bench"]
    b.add_argument("--threads", type=int, default=2)
    b.add_argument("--train-batches", type=int, nargs="+", default=[256, 4096])
    b.add_argument("--json", action="store_true")
    e = sub.choices["export"]
    e.add_argument("--out", required=True)
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--perturb", type=float, default=0.05, help="noise added to the initial weights")
    e.add_argument("--reference", help="also write a JSON with a fixed input and this model's outputs")
    args = p.parse_args()
    bench(args) if args.cmd == "bench" else export(args)


if __name__ == "__main__":
    main()
