"""How the training rows sit in the normalised α̂ space the denoiser sees, and the ideal denoiser.

Prints the median nearest-neighbour and random-pair distances of the training rows (after the
run's normalisation), the per-feature noise level σ* = NN distance / √d at which noise hides
which row a point came from, and the distance to the nearest training row of samples drawn
through our sampler with the ideal (empirical, closed-form) denoiser of those rows — a network
that fits the training rows exactly would copy them; anything it generates off them is a blend.

    python benchmarks/alpha_geometry.py                       # the default 900-row chairs artifact
    python benchmarks/alpha_geometry.py --shapes 10000 --basis-shapes 1000 --projected
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from spodify.config import ALPHA_NORMALIZATIONS, DataConfig, EncoderConfig
from spodify.diffusion.normalize import AlphaNormalizer
from spodify.diffusion.sampling import sample
from spodify.encoder.artifact import SpectralArtifact
from spodify.pipeline.prepare import prepare_artifact


class IdealDenoiser(torch.nn.Module):
    """D(x; σ) = Σ_i softmax_i(−‖x − y_i‖² / 2σ²) y_i: the exact minimiser of the denoising loss on rows Y."""

    def __init__(self, rows: torch.Tensor) -> None:
        super().__init__()
        self.rows = rows

    def forward(self, x: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
        s = sigma.reshape(-1, 1).to(torch.float64)
        w = (-torch.cdist(x.to(torch.float64), self.rows) ** 2 / (2 * s**2)).softmax(dim=1)
        return w @ self.rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shapes", type=int, default=1000)
    ap.add_argument("--basis-shapes", type=int, default=0, help="fit the basis on this many (random), project the rest")
    ap.add_argument("--projected", action="store_true", help="the projected unselected rows are training rows too")
    ap.add_argument("--d", type=int, default=512)
    ap.add_argument("--norm", default="minmax", choices=ALPHA_NORMALIZATIONS)
    ap.add_argument("--max-rows", type=int, default=3000, help="rows (a random subset) whose nearest neighbour among all rows is measured")
    ap.add_argument("--samples", type=int, default=20)
    ap.add_argument("--cache", default=".cache")
    args = ap.parse_args()
    data = DataConfig(num_shapes=args.shapes, select="random" if args.basis_shapes else "all", select_n=args.basis_shapes or None)
    art = SpectralArtifact.load(prepare_artifact(data, EncoderConfig(), args.cache, progress=True))
    alpha, _ = art.training_rows(args.d, include_projected=args.projected)
    Y = torch.as_tensor(AlphaNormalizer.fit(alpha, kind=args.norm).normalize(alpha), dtype=torch.float64)
    rng = np.random.default_rng(0)
    pick = torch.as_tensor(rng.choice(len(Y), min(len(Y), args.max_rows), replace=False))
    dist = torch.cdist(Y[pick], Y)  # (subset, all rows)
    dist[torch.arange(len(pick)), pick] = float("inf")  # not the row itself
    nn = float(dist.min(dim=1).values.median())
    pair = float(dist[:, pick][torch.isfinite(dist[:, pick])].median())
    x = sample(IdealDenoiser(Y), torch.randn(args.samples, Y.shape[1], generator=torch.Generator().manual_seed(0), dtype=torch.float64), num_steps=32)
    copy = float(torch.cdist(x, Y).min(dim=1).values.median())
    print("| rows | d | normalisation | median NN distance | median pair distance | σ* = NN/√d | ideal-denoiser samples: median distance to nearest row |")
    print("|---|---|---|---|---|---|---|")
    print(f"| {len(Y)} | {Y.shape[1]} | {args.norm} | {nn:.2f} | {pair:.2f} | {nn / np.sqrt(Y.shape[1]):.3f} | {copy:.1e} |")


if __name__ == "__main__":
    main()
