"""Moving the iso-surface: what extracting at g(δ) instead of g(0) does to connectivity and fidelity.

A decoded field is a low-pass of the limited SDF, so thin parts lose depth and can break; marching
cubes at the level g(δ) (δ voxels outside the surface, δ > 0 dilates) rejoins them, at a cost to
fidelity. For a run's samples and for the oracle (the first N validation chairs projected onto the
basis), at each δ:

  samples / oracle one piece %   decoded shapes in one connected component (`mesh_components`)
  oracle grid IoU                volumetric IoU on the R³ grid between the oracle's {field < g(δ)}
                                 and the source's {g(f) < g(0)} (its exact SDF sign, `limited_field`)
  oracle volume / source         the oracle's inside volume over the source's (1: no net bias)

    python benchmarks/surface_offset.py outputs/train/<run> --shapes 100 --offsets -0.5 -0.25 0 0.25 0.5 0.75 1

The samples are `<run>/samples/alpha.npy` (what evaluate.py drew: its guidance and latents), the first
--shapes of them; the oracle is validation (choosing settings), never test.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir")
    ap.add_argument("--alpha", default=None, help="sampled features (n, d) (default: <run>/samples/alpha.npy)")
    ap.add_argument("--shapes", type=int, default=100)
    ap.add_argument("--offsets", type=float, nargs="+", default=[-0.5, -0.25, 0.0, 0.25, 0.5, 0.75, 1.0])
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()

    from spodify.config import DataConfig, config_from_record
    from spodify.data.sources import list_sources
    from spodify.diffusion.generator import Generator, last_checkpoint
    from spodify.encoder.artifact import SpectralArtifact
    from spodify.encoder.decode import SpectralDecoder, field_to_mesh
    from spodify.encoder.encode import limited_field
    from spodify.encoder.limiter import apply_limiter, surface_level
    from spodify.metrics.mesh_quality import mesh_components

    torch.set_num_threads(a.threads)
    gen = Generator.from_checkpoint(last_checkpoint(a.run_dir), device="cpu")
    art, d = SpectralArtifact.load(gen.info["artifact_dir"]), gen.d
    st = art.meta["row_settings"]
    R = int(st["resolution"])
    levels = [
        float(apply_limiter(np.array([o / R]), st["limiter"], float(st.get("tanh_scale", 1.0)))[0]) for o in a.offsets
    ]
    dec = SpectralDecoder(art, d)
    samples = np.load(a.alpha or Path(a.run_dir) / "samples" / "alpha.npy")[: a.shapes, :d]
    val, ids = art.rows("validation", d)
    n = min(a.shapes, len(samples), len(val))
    by_id = {s.id: s for s in list_sources(config_from_record(DataConfig, art.meta["data"]))}

    def pieces(field: np.ndarray, level: float) -> int:
        mesh = field_to_mesh(field, level)
        return 0 if mesh is None else mesh_components(mesh)["n_components"]

    s_one, o_one, iou, vol = (np.zeros((n, len(levels))) for _ in range(4))
    t0 = time.perf_counter()
    for i in range(n):
        f = dec.fields(samples[i : i + 1])[0].numpy()
        s_one[i] = [pieces(f, lv) == 1 for lv in levels]
        f = dec.fields(val[i : i + 1])[0].numpy()
        o_one[i] = [pieces(f, lv) == 1 for lv in levels]
        inside = limited_field(by_id[ids[i]].load(), st)[0] < surface_level(st["limiter"])
        for j, lv in enumerate(levels):
            rec = f < lv
            iou[i, j] = (inside & rec).sum() / max(1, (inside | rec).sum())
            vol[i, j] = rec.sum() / max(1, inside.sum())
        if (i + 1) % 20 == 0:
            print(f"[surface_offset] {i + 1}/{n} ({time.perf_counter() - t0:.0f} s)", flush=True)
    se = 100 * np.sqrt(0.25 / n)
    print(f"\n{n} samples and {n} validation chairs, R = {R}, d = {d} (a share's s.e. ≤ {se:.1f} points)")
    print(
        "| δ (voxels) | level g(δ) | samples one piece % | oracle one piece % | oracle grid IoU | oracle volume / source |"
    )
    print("|---|---|---|---|---|---|")
    for j, (o, lv) in enumerate(zip(a.offsets, levels)):
        print(
            f"| {o:g} | {lv:.4f} | {100 * s_one[:, j].mean():.1f} | {100 * o_one[:, j].mean():.1f} | "
            f"{iou[:, j].mean():.4f} | {vol[:, j].mean():.3f} |"
        )


if __name__ == "__main__":
    main()
