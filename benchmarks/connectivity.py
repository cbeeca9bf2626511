"""Connectivity of a trained run's samples: sampler settings, feature truncation, and ceilings.

Scores the single-component share (`spodify.metrics.mesh_quality`) of ``--samples`` samples of
one checkpoint — cheap (no Chamfer), so it is the quick read on the one target Chamfer metrics
do not see: shapes that decode in one piece. Three tables, each optional:

* ``--sampler``: the run's sampler against other settings (steps, churn, σ_min, ρ, latent
  temperature); each setting is a JSON object of `spodify.diffusion.sampling.sample` keywords
  plus ``temperature`` (latents × t) and ``guidance`` (the autoguidance weight; default the run's).
* ``--truncate K …``: samples and the oracle decoded from their first K features (the rest
  set to the training mean): where in the spectrum the breaks are.
* ``--renoise S …``: validation shapes noised to σ = S (in α̂) and sampled back down to 0 by the
  model (SDEdit): small S tests the model's fine denoising, large S its choice of the coarse
  shape; where the share drops is the noise range that breaks the samples.
* ``--guidance W … [--guide CKPT]``: autoguidance (Karras et al. 2024): the run's network guided
  by a weaker one — the run's own guide (trained with guide.enabled=true), or the main EMA
  network of another checkpoint on the same artifact (a smaller run, an earlier snapshot), or
  with ``--guide-network guide`` that checkpoint's own guide (a guide trained for a fraction of the run) —
  D = D_guide + w (D_run − D_guide), at each weight w (1 = the run alone), at every σ or only
  inside ``--guidance-interval LO HI`` (the run's own setting is guide.sigma_lo/hi; this table
  uses the flag, default every σ, so a table means the same on any run).
* ``--ceilings``: the same share for rows that are not generated — the basis's fit rows,
  projected training rows, validation chairs projected onto the basis, and the oracle with
  Gaussian noise of a given size per feature in α̂.

    python benchmarks/connectivity.py outputs/train/<run> --sampler --truncate 512 256 192 --ceilings
    python benchmarks/connectivity.py <run> --renoise 0.02 0.1 0.3 1 3 80 --samples 100
    python benchmarks/connectivity.py <run> --guidance 1 1.5 2 3          # the run's own guide, every σ
    python benchmarks/connectivity.py <run> --guidance 3 5 --guidance-interval 0 1
    python benchmarks/connectivity.py <run> --guide <run>/checkpoints/<early>.ckpt --guidance 2
    python benchmarks/connectivity.py <run> --guide <run>/checkpoints/<early>.ckpt --guide-network guide --guidance 3
    python benchmarks/connectivity.py <run> --sampler-settings '{"num_steps": 32}' '{"S_churn": 40, "S_min": 0.05, "S_max": 50, "S_noise": 1.003}'
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from spodify.diffusion.generator import Generator, last_checkpoint
from spodify.diffusion.sampling import autoguided, sample, sample_heun, sigmas
from spodify.encoder.artifact import SpectralArtifact
from spodify.encoder.decode import SpectralDecoder
from spodify.metrics.mesh_quality import mesh_quality

DEFAULT_SETTINGS = [
    {},
    {"num_steps": 32},
    {"num_steps": 128},
    {"num_steps": 256},
    {"S_churn": 10, "S_min": 0.05, "S_max": 50, "S_noise": 1.003},
    {"S_churn": 40, "S_min": 0.05, "S_max": 50, "S_noise": 1.003},
    {"sigma_min": 0.0005},
    {"rho": 7.0},
    {"temperature": 0.9},
    {"temperature": 0.8},
]


def score(decoder: SpectralDecoder, alpha: np.ndarray) -> dict:
    """Single-component %, mean components and with-floaters % of the decoded rows (B, d)."""
    q = mesh_quality(decoder.meshes(alpha))
    return {"single %": q["single_component"], "components": q["mean_components"], "floaters %": q["with_floaters"]}


def std_ratio(alpha: np.ndarray, train: np.ndarray) -> str:
    """Samples' per-feature std over the training rows', averaged over features 1–32, 33–256, 257–d."""
    r = alpha.std(0) / np.maximum(train.std(0), 1e-12)
    return " / ".join(f"{r[a:b].mean():.2f}" for a, b in ((0, 32), (32, 256), (256, len(r))) if b > a and a < len(r))


def table(title: str, header: list[str], rows: list[list]) -> None:
    print(f"\n{title}\n| " + " | ".join(header) + " |\n|" + "---|" * len(header))
    for r in rows:
        print("| " + " | ".join(f"{v:.2f}" if isinstance(v, float) else str(v) for v in r) + " |", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir", help="a training run directory (its checkpoints/last.ckpt is used)")
    ap.add_argument("--samples", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--sampler", action="store_true", help="the default sweep of sampler settings")
    ap.add_argument("--sampler-settings", nargs="*", default=None, help="JSON objects instead of the default sweep")
    ap.add_argument("--truncate", nargs="*", type=int, default=[], help="decode from the first K features")
    ap.add_argument("--renoise", nargs="*", type=float, default=[], help="σ levels for the held-out SDEdit test")
    ap.add_argument("--guide", default=None, help="a checkpoint (or run directory) of a weaker model on the same artifact")
    ap.add_argument("--guide-network", choices=["main", "guide"], default="main",
                    help="which EMA network of --guide guides: its main one, or its own autoguidance guide "
                         "(a keep_checkpoints snapshot's guide: the guide trained for a fraction of the run)")
    ap.add_argument("--guidance", nargs="*", type=float, default=[], help="autoguidance weights w (1 = no guidance)")
    ap.add_argument("--guidance-interval", nargs=2, type=float, default=[0.0, float("inf")], metavar=("LO", "HI"),
                    help="guide only for σ in [LO, HI] (default: every σ)")
    ap.add_argument("--ceilings", action="store_true")
    ap.add_argument("--noise", nargs="*", type=float, default=[0.02, 0.05, 0.1, 0.2], help="per-feature noise in α̂ for --ceilings")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    gen = Generator.from_checkpoint(last_checkpoint(args.run_dir), device="cpu")
    art = SpectralArtifact.load(gen.info["artifact_dir"])
    dec = SpectralDecoder(art, gen.d)
    train, _ = art.training_rows(gen.d, include_projected=gen.trains_on_projected)
    rng = np.random.default_rng(args.seed)
    oracle = train[rng.choice(len(train), min(args.samples, len(train)), replace=False)]
    latents = torch.randn(args.samples, gen.d, generator=torch.Generator().manual_seed(args.seed))
    print(f"run {args.run_dir}: d = {gen.d}, {len(train)} training rows, {args.samples} samples, sampler {gen.sampler}, "
          f"guidance {gen.guidance} (the run's; --sampler, --truncate and --ceilings sample with it, --renoise without)")

    settings = [json.loads(s) for s in args.sampler_settings] if args.sampler_settings else (DEFAULT_SETTINGS if args.sampler else [])
    rows = []
    for s in settings:
        t0 = time.perf_counter()
        kw = dict(s)
        temperature = float(kw.pop("temperature", 1.0))
        guidance = kw.pop("guidance", None)  # autoguidance weight (None: the run's)
        if kw.get("S_churn"):
            kw["generator"] = torch.Generator().manual_seed(args.seed + 1)
        a = gen.sample_alpha(latents * temperature, guidance=guidance, **kw)
        q = score(dec, a)
        rows.append([json.dumps(s) if s else "the run's sampler", q["single %"], q["components"], q["floaters %"], std_ratio(a, train),
                     f"{time.perf_counter() - t0:.0f}"])
    if rows:
        table("sampler settings", ["setting", "single %", "components", "floaters %", "std ratio (1-32 / 33-256 / 257-d)", "s"], rows)

    if args.guidance:
        if args.guide is None and gen.guide is None:
            ap.error("--guidance needs --guide, or a run trained with guide.enabled=true")
        if args.guide is None:
            guide_net, name = gen.guide, "the run's own guide (guide_ema)"
        else:
            path = Path(args.guide)
            other = Generator.from_checkpoint(last_checkpoint(path) if path.is_dir() else path, device="cpu")
            if other.info.get("artifact_hash") != gen.info.get("artifact_hash"):
                ap.error(f"{args.guide} was trained on another artifact than {args.run_dir}")
            if args.guide_network == "guide":
                if other.guide is None:
                    ap.error(f"{args.guide} has no autoguidance guide (trained without guide.enabled)")
                guide_net, name = other.guide, f"{args.guide} (its guide's EMA network)"
            else:
                guide_net, name = other.net, f"{args.guide} (its main EMA network)"
        lo, hi = args.guidance_interval
        print(f"guide: {name}, {sum(p.numel() for p in guide_net.parameters())} parameters; σ in [{lo}, {hi}]")
        rows = []
        for w in args.guidance:
            t0 = time.perf_counter()
            with torch.no_grad():
                x = sample(autoguided(gen.net.eval(), guide_net.eval(), w, lo, hi), latents, **gen.sampler)
            a = gen.normalizer.denormalize(x.cpu().numpy())
            q = score(dec, a)
            rows.append([w, q["single %"], q["components"], q["floaters %"], std_ratio(a, train), f"{time.perf_counter() - t0:.0f}"])
        table("autoguidance", ["w", "single %", "components", "floaters %", "std ratio (1-32 / 33-256 / 257-d)", "s"], rows)

    if args.truncate or args.ceilings:
        samples = gen.sample_alpha(latents)
    if args.truncate:
        mean = train.mean(0)
        rows = []
        for k in args.truncate:
            k = max(1, min(k, gen.d))
            cut = lambda x: np.concatenate([x[:, :k], np.broadcast_to(mean[k:], (len(x), gen.d - k))], axis=1)  # noqa: E731
            rows.append([k, score(dec, cut(samples))["single %"], score(dec, cut(oracle))["single %"]])
        table("decoded from the first K features (the rest = training mean)", ["K", "samples single %", "oracle single %"], rows)

    if args.renoise:
        held = art.rows("validation", gen.d)[0][: args.samples]  # tuning tools read the validation split, never test
        y = torch.as_tensor(gen.normalizer.normalize(held), dtype=torch.float64)
        kw = gen.sampler
        schedule = sigmas(kw["num_steps"], kw["sigma_min"], kw["sigma_max"], kw["rho"])
        noise = torch.Generator().manual_seed(args.seed)
        q0 = score(dec, held)
        rows = [[0.0, q0["single %"], q0["components"], 0.0]]
        for s in args.renoise:
            steps = torch.cat([torch.tensor([s], dtype=torch.float64), schedule[schedule < s]])
            with torch.no_grad():
                out = sample_heun(gen.net, y + s * torch.randn(y.shape, generator=noise, dtype=torch.float64), steps)
            q = score(dec, gen.normalizer.denormalize(out.cpu().numpy()))
            moved = float(torch.linalg.vector_norm(out.cpu() - y, dim=1).median())
            rows.append([s, q["single %"], q["components"], moved])
        table(f"{len(held)} validation shapes noised to σ and sampled back by the model", ["σ", "single %", "components", "median ‖α̂_out − α̂_in‖"], rows)

    if args.ceilings:
        n = args.samples
        rows = [["samples", *score(dec, samples).values()], ["oracle (random training rows)", *score(dec, oracle).values()],
                ["fit rows (in the SVD)", *score(dec, art.features[:n, : gen.d]).values()]]
        projected = art.rows("projected", gen.d)[0][:n]
        if len(projected):
            rows.append(["projected training rows (not in the SVD)", *score(dec, projected).values()])
        rows.append(["validation shapes projected onto the basis", *score(dec, art.rows("validation", gen.d)[0][:n]).values()])
        y = gen.normalizer.normalize(oracle)
        for s in args.noise:
            rows.append([f"oracle + N(0, {s}²) per feature in α̂", *score(dec, gen.normalizer.denormalize(y + s * rng.standard_normal(y.shape))).values()])
        table("ceilings: rows that are not generated", ["rows", "single %", "components", "floaters %"], rows)


if __name__ == "__main__":
    main()
