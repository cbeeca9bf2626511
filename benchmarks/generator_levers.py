"""Generator levers on the embedded chairs: which settings make samples that are chairs.

Trains the EDM denoiser in plain PyTorch (the same EDMPrecond, MLPDenoiser and sampler as
train.py, no Lightning) under one setting, samples, decodes and scores against validation
chairs beside two baselines measured in the same run on the same references:

  oracle    training chairs decoded through the same basis (the representation's ceiling)
  gaussian  a full-covariance Gaussian fitted to the training α, sampled and decoded

    python benchmarks/generator_levers.py --name base --steps 4000
    python benchmarks/generator_levers.py --name std --norm standard --weighting basis

Prints one table row per run and appends it to --out (JSON lines). Scores use fewer points
than the protocol (--points 1024) so a lever costs seconds to score; evaluate.py is the protocol.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np
import torch

from spodify.baselines import BASELINES, baseline_alpha
from spodify.config import ALPHA_NORMALIZATIONS, DataConfig, EncoderConfig
from spodify.diffusion.denoiser import MLPDenoiser
from spodify.diffusion.edm import EDMPrecond
from spodify.diffusion.loss import SpoDifyLoss
from spodify.diffusion.normalize import AlphaNormalizer
from spodify.diffusion.sampling import sample
from spodify.encoder.artifact import SpectralArtifact
from spodify.encoder.decode import decode_features
from spodify.metrics import generation_metrics, mesh_quality, novelty
from spodify.pipeline.evaluate import pointclouds
from spodify.pipeline.prepare import prepare_artifact


def artifact_for(args) -> SpectralArtifact:
    data = DataConfig(num_shapes=args.shapes, select="random" if args.basis_shapes else "all", select_n=args.basis_shapes or None)
    enc = EncoderConfig(resolution=args.resolution, tanh_scale=args.k, workers=args.workers)
    return SpectralArtifact.load(prepare_artifact(data, enc, args.cache, progress=True))


def train_and_sample(train_alpha: np.ndarray, args) -> tuple[np.ndarray, dict]:
    torch.manual_seed(args.seed)
    norm = AlphaNormalizer.fit(train_alpha, kind=args.norm)
    y_all = torch.as_tensor(norm.normalize(train_alpha), dtype=torch.float32)
    d = y_all.shape[1]
    sigma_data = float(y_all.std()) if args.sigma_data <= 0 else args.sigma_data
    net = MLPDenoiser(d, width=args.width, depth=args.depth, emb_dim=args.emb, dropout=args.dropout)
    D = EDMPrecond(net, sigma_data)
    ema = EDMPrecond(MLPDenoiser(d, width=args.width, depth=args.depth, emb_dim=args.emb), sigma_data)
    ema.load_state_dict(D.state_dict())
    ema.requires_grad_(False)
    opt = torch.optim.AdamW(D.parameters(), lr=args.lr, weight_decay=args.wd, fused=True)
    # the package's loss: (1 − λ) L_α + λ L_C, L_C the basis-energy-weighted mean (spodify.diffusion.loss)
    loss_fn = SpoDifyLoss(args.lam, torch.as_tensor(norm.alpha_min, dtype=torch.float32),
                          torch.as_tensor(norm.scale, dtype=torch.float32), args.P_mean, args.P_std)
    g = torch.Generator().manual_seed(args.seed)
    t0 = time.perf_counter()
    losses = []
    for step in range(args.steps):
        lr = args.lr * min(1.0, (step + 1) / max(args.warmup, 1))
        if args.cosine:
            lr *= 0.5 * (1 + math.cos(math.pi * step / args.steps))
        for gr in opt.param_groups:
            gr["lr"] = lr
        y = y_all[torch.randint(0, len(y_all), (args.batch,), generator=g)]
        loss = loss_fn(D, y, generator=g).loss.mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(D.parameters(), 1.0)
        opt.step()
        beta = min(args.ema, (1 + step) / (10 + step))
        with torch.no_grad():
            torch._foreach_lerp_(list(ema.parameters()), list(D.parameters()), 1 - beta)
        losses.append(loss.item())
        if (step + 1) % 2000 == 0:
            print(f"step {step + 1}: loss {np.mean(losses[-500:]):.4f}, {(step + 1) / (time.perf_counter() - t0):.1f} it/s", flush=True)
    train_s = time.perf_counter() - t0
    ema.eval()
    gs = torch.Generator().manual_seed(1000 + args.seed)
    lat = torch.randn(args.samples, d, generator=gs)
    x = sample(ema, lat, num_steps=args.sampler_steps, S_churn=args.churn, generator=gs).numpy()
    return norm.denormalize(x), {"train_s": train_s, "it_per_s": args.steps / train_s, "loss_last": float(np.mean(losses[-200:]))}


def score(meshes, refs_pc, args, train_pc=None, heldout_novelty=None) -> dict:
    q = mesh_quality(meshes)
    pc, keep = pointclouds(meshes, args.points, 0, "unit_cube", "points")
    gm = generation_metrics(pc, refs_pc, progress=False)
    out = {"mmd": gm["mmd_cd"], "cov": gm["cov_cd"], "nna": gm["nna_cd"], "jsd": gm["jsd"],
           "single": q["single_component"], "floaters": q["with_floaters"], "empty": q["n_empty"]}
    if train_pc is not None:
        med = float(np.median(novelty(pc, train_pc, progress=False)["distances"])) * 1e3
        out.update({"novelty": med, "novelty_ratio": med / heldout_novelty})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--name", default="run")
    ap.add_argument("--shapes", type=int, default=1000)
    ap.add_argument("--basis-shapes", type=int, default=0, help="fit the basis on this many (random), project the rest")
    ap.add_argument("--projected", action="store_true", help="train on the projected unselected rows too")
    ap.add_argument("--resolution", type=int, default=64)
    ap.add_argument("--k", type=float, default=1.0)
    ap.add_argument("--d", type=int, default=512)
    ap.add_argument("--norm", default="minmax", choices=ALPHA_NORMALIZATIONS)
    ap.add_argument("--lam", type=float, default=0.0, help="0: uniform per-dim weights; 1: basis-energy weights")
    ap.add_argument("--sigma-data", type=float, default=0.0)
    ap.add_argument("--P-mean", type=float, default=-1.2)
    ap.add_argument("--P-std", type=float, default=1.2)
    ap.add_argument("--width", type=int, default=128)
    ap.add_argument("--depth", type=int, default=2)
    ap.add_argument("--emb", type=int, default=64)
    ap.add_argument("--dropout", type=float, default=0.0)
    ap.add_argument("--lr", type=float, default=5e-4)
    ap.add_argument("--wd", type=float, default=0.0)
    ap.add_argument("--warmup", type=int, default=0)
    ap.add_argument("--cosine", action="store_true")
    ap.add_argument("--ema", type=float, default=0.999)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--samples", type=int, default=100)
    ap.add_argument("--refs", type=int, default=100)
    ap.add_argument("--sampler-steps", type=int, default=32)
    ap.add_argument("--churn", type=float, default=0.0)
    ap.add_argument("--points", type=int, default=1024)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--baselines", action="store_true", help="also score the oracle and the Gaussian")
    ap.add_argument("--novelty", type=int, default=0, help="median CD to the nearest of this many training shapes, beside the held-out shapes' own")
    ap.add_argument("--cache", default=".cache")
    ap.add_argument("--out", default="outputs/levers.jsonl")
    ap.add_argument("--save-meshes", default="")
    args = ap.parse_args()
    torch.set_num_threads(1)

    art = artifact_for(args)
    from spodify.pipeline.evaluate import _source_meshes  # noqa: PLC0415

    train_alpha, _ = art.training_rows(args.d, include_projected=args.projected)
    refs = _source_meshes(art.meta, art.split_ids("validation")[: args.refs], "validation references")  # tuning: never the test split
    refs_pc, _ = pointclouds(refs, args.points, 1_000_003, "unit_cube", "points: refs")
    nov = {}
    if args.novelty:
        _, train_ids = art.training_rows(args.d, include_projected=args.projected)
        train_pc, _ = pointclouds(_source_meshes(art.meta, train_ids[: args.novelty], "training"), args.points, 7, "unit_cube", "points: training")
        held = float(np.median(novelty(refs_pc, train_pc, progress=False)["distances"])) * 1e3
        nov = {"train_pc": train_pc, "heldout_novelty": held}
        print(f"held-out novelty median (CD x1e3, {len(train_pc)} training shapes): {held:.3f}")
    rows = []
    if args.baselines:
        for name in BASELINES:
            a = baseline_alpha(name, train_alpha, args.samples, seed=args.seed)
            rows.append({"name": name, "n_train": len(train_alpha), **score(decode_features(a, art, progress=False), refs_pc, args, **nov)})
    alpha, info = train_and_sample(train_alpha, args)
    meshes = decode_features(alpha, art, progress=False)
    if args.save_meshes:
        from spodify.viz.render import render_meshes

        render_meshes(meshes[:16], Path(args.save_meshes))
    rows.append({"name": args.name, "n_train": len(train_alpha), **info, **score(meshes, refs_pc, args, **nov),
                 "args": {k: v for k, v in vars(args).items() if k not in ("cache", "out")}})
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, "a") as fh:
        for r in rows:
            fh.write(json.dumps(r) + "\n")
    for r in rows:
        print(f"{r['name']:>12} n={r['n_train']:5d} MMD {r['mmd']:.2f} COV {r['cov']:.0f} 1-NNA {r['nna']:.1f} JSD {r['jsd']:.3f} "
              f"single {r['single']:.0f}% floaters {r['floaters']:.0f}%" + (f" novelty {r['novelty']:.2f} ({r['novelty_ratio']:.2f}x held-out)" if "novelty" in r else "") + (f" ({r['it_per_s']:.0f} it/s)" if "it_per_s" in r else ""))


if __name__ == "__main__":
    main()
