"""Average a run's kept snapshots into other EMA profiles after training (post-hoc EMA, EDM2).

    python scripts/average_snapshots.py outputs/train/<run> --gamma 2 4 7
    # → outputs/train/<run>/posthoc/gamma_2/ … : run directories that generate.py, evaluate.py
    #   and benchmarks/connectivity.py read as any run

The run must be trained with keep_checkpoints=true (checkpoints/step_NNNNNN.ckpt every
checkpoint_every_n_steps); the weights are spodify.training.posthoc_ema.snapshot_weights.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from spodify.training.posthoc_ema import snapshot_paths, write_averaged_run  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--gamma", type=float, nargs="+", required=True, help="power-profile exponents γ (weights ∝ τ^γ)")
    ap.add_argument("--out", type=Path, default=None, help="where the averaged runs go (default: <run_dir>/posthoc)")
    args = ap.parse_args(argv)
    try:
        paths = snapshot_paths(args.run_dir)
    except FileNotFoundError as e:
        ap.error(str(e))
    out_root = args.out or args.run_dir / "posthoc"
    print(f"{len(paths)} snapshots: {', '.join(p.name for p in paths)}")
    for g in args.gamma:
        out = write_averaged_run(args.run_dir, g, out_root / f"gamma_{g:g}")
        w = json.loads((out / "run.json").read_text())["posthoc_ema"]["weights"]
        print(f"γ = {g:g}: weights {' '.join(f'{x:.3f}' for x in w)} → {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
