"""Training and sampling speed of the spectral diffusion model, printed as Markdown tables.

    python benchmarks/train.py                 # everything (~10 min on 2 CPU cores)
    python benchmarks/train.py --quick         # fewer steps, no 130³ basis
    python benchmarks/train.py --only basis    # sections: basis data width batch threads ema overhead generation

Every training measurement runs the real Lightning stack (SpectralDataModule +
SpoDifyModule + Trainer, TensorBoard logger on, validation and previews off) in a
fresh subprocess, so its peak memory (ru_maxrss; CUDA max allocated on a GPU) is its
own. it/s = optimiser steps per second of wall-clock time after `warmup` steps;
it/CPU-s = steps per second of this process' CPU time (with 1 thread: the rate an idle
core would give, much less sensitive to other work on a shared machine). Batch 32, d = 512,
λ = 0.3, over synthetic artifacts with random orthonormal bases (timing does not depend
on the basis' values): R = 64 → m = 34³, R = 256 → m = 130³ (a 4.5 GB float32 basis).

Sections:
  basis       closed-form L_C vs materialised L_C = ‖(denorm(D) − denorm(α̂)) V_dᵀ‖²/m
  data        batches indexed on the device vs a torch DataLoader over the same tensor
  width       it/s and parameters vs MLP width (depth 2)
  batch       it/s and rows/s vs batch size (32, 64 — the default — and 128)
  threads     torch threads 1 vs 2
  ema         EMA every step vs every 4 steps
  overhead    the same step in a bare PyTorch loop vs Lightning, and with torch.compile
  generation  EDM Heun, 64 steps (127 evaluations), seconds per object at batch 1 and 32
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

R_TO_C = {64: 34, 256: 130}  # coif1 low-pass size of an R³ grid


def artifact_for(cache: Path, R: int, rank: int = 512, n_fit: int = 900, n_heldout: int = 100) -> Path:
    from spodify.encoder.artifact import artifact_is_complete
    from spodify.testing import make_synthetic_artifact

    root = cache / f"bench-R{R}-r{rank}"
    if not artifact_is_complete(root):
        c = R_TO_C[R]
        t = time.perf_counter()
        make_synthetic_artifact(root, n_fit=n_fit, n_heldout=n_heldout, coeff_shape=(c, c, c), rank=rank, basis="random")
        print(f"  (built synthetic artifact R={R}, m={c}³, in {time.perf_counter() - t:.0f} s)", file=sys.stderr)
    return root


# ----------------------------------------------------------------------------- one measurement (subprocess)


def worker(spec: dict) -> dict:
    import lightning.pytorch as pl
    import torch
    from omegaconf import OmegaConf

    from spodify.config import TrainConfig
    from spodify.training.run import build, peak_rss_mb

    torch.set_num_threads(spec.get("threads", 2))
    cfg = OmegaConf.structured(TrainConfig)
    cfg.d = spec.get("d", 512)
    cfg.artifact_dir = spec["artifact"]
    cfg.batch_size = spec.get("batch_size", 32)
    cfg.loss["lambda"] = spec.get("lam", 0.3)
    cfg.loss.basis_mode = spec.get("basis_mode", "closed_form")
    cfg.data_on_device = spec.get("on_device", True)
    cfg.model.width = spec.get("width", cfg.model.width)
    cfg.model.depth = spec.get("depth", cfg.model.depth)
    cfg.ema.update_every = spec.get("ema_every", cfg.ema.update_every)
    cfg.compile = spec.get("compile", False)
    cfg.monitor.preview_every_n_steps = 0
    warmup, steps = spec.get("warmup", 20), spec["steps"]
    cfg.trainer.merge_with({"max_steps": warmup + steps, "limit_val_batches": 0, "enable_checkpointing": False,
                    "enable_progress_bar": False, "accelerator": spec.get("accelerator", "auto")})
    times: dict[str, float] = {}

    class Timer(pl.Callback):
        def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
            if trainer.global_step == warmup:
                if pl_module.device.type == "cuda":
                    torch.cuda.synchronize()
                times["t0"], times["c0"] = time.perf_counter(), time.process_time()
            elif trainer.global_step == warmup + steps:
                if pl_module.device.type == "cuda":
                    torch.cuda.synchronize()
                times["t1"], times["c1"] = time.perf_counter(), time.process_time()

    with tempfile.TemporaryDirectory() as tmp:
        dm, module, trainer = build(cfg, Path(tmp))
        trainer.callbacks.append(Timer())
        trainer.fit(module, datamodule=dm)
    dev = module.device
    out = {
        "it_per_s": steps / (times["t1"] - times["t0"]),
        "it_per_cpu_s": steps / (times["c1"] - times["c0"]),
        "num_parameters": module.num_parameters,
        "peak_rss_mb": peak_rss_mb(),
        "device": str(dev),
    }
    if dev.type == "cuda":
        out["cuda_max_allocated_mb"] = torch.cuda.max_memory_allocated(dev) / 2**20
    return out


def plain_worker(spec: dict) -> dict:
    """The same step (SpoDifyModule's loss, clipping, fused AdamW, EMA) in a bare PyTorch loop: Lightning's overhead."""
    import torch
    from omegaconf import OmegaConf

    from spodify.config import TrainConfig
    from spodify.training.datamodule import SpectralDataModule
    from spodify.training.module import SpoDifyModule
    from spodify.training.run import peak_rss_mb

    torch.set_num_threads(spec.get("threads", 2))
    cfg = OmegaConf.structured(TrainConfig)
    dm = SpectralDataModule(512, 32, artifact_dir=spec["artifact"])
    dm.setup("fit")
    module = SpoDifyModule.from_config(cfg)
    module.set_data_stats(dm.normalizer, dm.sigma_data, {"m": dm.num_coefficients})
    opt = module.configure_optimizers()
    batches = iter(())

    def step() -> None:
        nonlocal batches
        try:
            y = next(batches)
        except StopIteration:
            batches = iter(dm.train_dataloader())
            y = next(batches)
        loss = module.training_step(y, 0)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        module.configure_gradient_clipping(opt)
        opt.step()
        module._update_ema()

    for _ in range(spec.get("warmup", 20)):
        step()
    t, c = time.perf_counter(), time.process_time()
    for _ in range(spec["steps"]):
        step()
    return {"it_per_s": spec["steps"] / (time.perf_counter() - t), "it_per_cpu_s": spec["steps"] / (time.process_time() - c),
            "num_parameters": module.num_parameters,
            "peak_rss_mb": peak_rss_mb(), "device": "cpu"}


def generation_worker(spec: dict) -> dict:
    import torch

    from spodify.diffusion.denoiser import MLPDenoiser
    from spodify.diffusion.edm import EDMPrecond
    from spodify.diffusion.sampling import sample

    torch.set_num_threads(spec.get("threads", 2))
    dev = torch.device("cuda" if torch.cuda.is_available() and spec.get("accelerator", "auto") != "cpu" else "cpu")
    from spodify.config import ModelConfig

    m = ModelConfig()
    net = EDMPrecond(MLPDenoiser(512, spec.get("width", m.width), spec.get("depth", m.depth), m.emb_dim), sigma_data=1.0)
    net = net.to(dev).eval()
    out = {}
    for B in spec["batches"]:
        z = torch.randn(B, 512, device=dev)
        sample(net, z, num_steps=4)  # warm-up
        reps = max(1, spec.get("min_objects", 32) // B)
        t = time.perf_counter()
        for _ in range(reps):
            sample(net, z, num_steps=64)
        if dev.type == "cuda":
            torch.cuda.synchronize()
        out[str(B)] = (time.perf_counter() - t) / (reps * B)
    out["device"] = str(dev)
    return out


def run_once(spec: dict, kind: str = "train") -> dict:
    """One measurement in a fresh subprocess (its own peak memory)."""
    env = dict(os.environ, OMP_NUM_THREADS=str(spec.get("threads", 2)), PYTHONWARNINGS="ignore")
    p = subprocess.run([sys.executable, __file__, f"--{kind}-worker", json.dumps(spec)], capture_output=True, text=True, env=env)
    if p.returncode != 0:
        return {"error": (p.stderr.strip().splitlines() or ["?"])[-1]}
    return json.loads(p.stdout.strip().splitlines()[-1])


def run_all(specs: list[dict], repeats: int = 1, kind: str = "train") -> list[dict]:
    """Measure every spec `repeats` times, interleaved (A B A B …), keeping each one's best it/s.

    Interleaving spreads the disturbance of other work on a shared machine over all
    configurations instead of penalising whichever ran during a busy minute.
    """
    best: list[dict | None] = [None] * len(specs)
    for _ in range(repeats):
        for i, spec in enumerate(specs):
            if spec.get("once") and best[i] is not None:
                continue
            res = run_once(spec, spec.get("kind", kind))
            if best[i] is None or "error" in best[i] or res.get("it_per_s", 0) > best[i].get("it_per_s", 0):
                best[i] = res
    return best  # type: ignore[return-value]


def run(spec: dict, kind: str = "train", repeats: int = 1) -> dict:
    return run_all([spec], repeats, kind)[0]


# ----------------------------------------------------------------------------- tables


def fmt_train(res: dict) -> str:
    """it/s (wall clock) | it per CPU-second | peak memory."""
    if "error" in res:
        return f"error: {res['error'][:80]} | | |"
    mem = f"{res['peak_rss_mb']:.0f}" + (f" (CUDA {res['cuda_max_allocated_mb']:.0f})" if "cuda_max_allocated_mb" in res else "")
    return f"{res['it_per_s']:.1f} | {res.get('it_per_cpu_s', float('nan')):.1f} | {mem}"


def load_now() -> str:
    try:
        return " / ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "?"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fewer steps; skip the 130³ basis")
    ap.add_argument("--only", nargs="*", default=None, help="sections to run")
    ap.add_argument("--steps", type=int, default=300, help="timed steps per closed-form measurement")
    ap.add_argument("--repeats", type=int, default=2, help="runs per measurement (best kept)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--cache", default=str(ROOT / ".cache" / "bench"))
    ap.add_argument("--train-worker", help=argparse.SUPPRESS)
    ap.add_argument("--generation-worker", help=argparse.SUPPRESS)
    ap.add_argument("--plain-worker", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.train_worker:
        print(json.dumps(worker(json.loads(args.train_worker))))
        return
    if args.plain_worker:
        print(json.dumps(plain_worker(json.loads(args.plain_worker))))
        return
    if args.generation_worker:
        print(json.dumps(generation_worker(json.loads(args.generation_worker))))
        return

    import torch

    sections = args.only or ["basis", "data", "width", "batch", "threads", "ema", "overhead", "generation"]
    steps = 100 if args.quick else args.steps
    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    th = args.threads
    print("# SpoDify training benchmark\n")
    print(f"torch {torch.__version__}, {os.cpu_count()} CPUs, torch threads {th}, "
          f"CUDA {'yes: ' + torch.cuda.get_device_name(0) if torch.cuda.is_available() else 'no'}; "
          f"load average at start {load_now()}; batch 32 (except the batch section), d = 512, λ = 0.3, default model (conf/model/mlp.yaml)\n")
    base = {"threads": th, "steps": steps, "warmup": 20}
    a64 = str(artifact_for(cache, 64))

    if "basis" in sections:
        print("## L_C: closed form vs materialised basis\n")
        print("| R | m | basis_mode | it/s | it/CPU-s | peak RSS MB |\n|---|---|---|---|---|---|")
        Rs = [64] if args.quick else [64, 256]
        rows, specs = [], []
        for R in Rs:
            art = a64 if R == 64 else str(artifact_for(cache, R))
            for mode in ("closed_form", "materialize"):
                spec = dict(base, artifact=art, basis_mode=mode)
                if mode == "materialize":
                    spec.update(steps=max(5, steps // (4 if R == 64 else 60)), warmup=3 if R == 256 else 10, once=R == 256)
                rows.append((R, mode))
                specs.append(spec)
        for (R, mode), res in zip(rows, run_all(specs, args.repeats)):
            c = R_TO_C[R]
            print(f"| {R} | {c}³ = {c**3:,} | {mode} | {fmt_train(res)} |", flush=True)
        print()

    if "data" in sections:
        print("## Data path (closed form, R = 64)\n")
        print("| batches from | model | it/s | it/CPU-s | peak RSS MB |\n|---|---|---|---|---|")
        names = ("α̂ on the device, indexed per step", "torch DataLoader (TensorDataset, shuffle)")
        rows = [(n, w) for w in (None, 256) for n in names]
        specs = [dict(base, artifact=a64, on_device=n == names[0], **({"width": w} if w else {})) for n, w in rows]
        for (name, w), res in zip(rows, run_all(specs, args.repeats)):
            model = f"width {w} ({res.get('num_parameters', 0) / 1e6:.2f} M)" if w else f"default ({res.get('num_parameters', 0) / 1e6:.2f} M)"
            print(f"| {name} | {model} | {fmt_train(res)} |", flush=True)
        print()

    if "width" in sections:
        print("## Width (depth 2, closed form)\n")
        print("| width | parameters | it/s | it/CPU-s | peak RSS MB |\n|---|---|---|---|---|")
        widths = (256, 512, 768, 1024, 2048)
        specs = [dict(base, artifact=a64, width=w, steps=max(50, steps * 768 // max(w, 768))) for w in widths]
        for w, res in zip(widths, run_all(specs, args.repeats)):
            n = res.get("num_parameters", 0)
            print(f"| {w} | {n / 1e6:.2f} M | {fmt_train(res)} |", flush=True)
        print()

    if "batch" in sections:
        print("## Batch size (default model and guide, closed form)\n")
        print("| batch_size | it/s | it/CPU-s | peak RSS MB | rows/s | steps/s vs batch 32 |\n|---|---|---|---|---|---|")
        sizes = (32, 64, 128)
        results = run_all([dict(base, artifact=a64, batch_size=b) for b in sizes], args.repeats)
        ref = results[0].get("it_per_s", float("nan"))
        for b, res in zip(sizes, results):
            it = res.get("it_per_s", float("nan"))
            print(f"| {b} | {fmt_train(res)} | {it * b:.0f} | {it / ref:.2f} |", flush=True)
        print()

    if "threads" in sections:
        print("## Torch threads (default model, closed form)\n")
        print("| threads | it/s | it/CPU-s | peak RSS MB |\n|---|---|---|---|")
        for t, res in zip((1, 2), run_all([dict(base, artifact=a64, threads=t) for t in (1, 2)], args.repeats)):
            print(f"| {t} | {fmt_train(res)} |", flush=True)
        print()

    if "ema" in sections:
        print("## EMA update interval (default model, closed form)\n")
        print("| ema.update_every | it/s | it/CPU-s | peak RSS MB |\n|---|---|---|---|")
        for k, res in zip((1, 4), run_all([dict(base, artifact=a64, ema_every=k) for k in (1, 4)], args.repeats)):
            print(f"| {k} | {fmt_train(res)} |", flush=True)
        print()

    if "overhead" in sections:
        print("## Framework overhead and torch.compile (default model, closed form)\n")
        print("| loop | it/s | it/CPU-s | peak RSS MB |\n|---|---|---|---|")
        names = ("bare PyTorch (same loss, clipping, fused AdamW, EMA)", "Lightning (SpoDifyModule + Trainer)",
                 "Lightning + torch.compile (denoiser)")
        specs = [dict(base, artifact=a64, kind="plain"), dict(base, artifact=a64), dict(base, artifact=a64, compile=True, warmup=30)]
        for name, res in zip(names, run_all(specs, args.repeats)):
            print(f"| {name} | {fmt_train(res)} |", flush=True)
        print()

    if "generation" in sections:
        print("## Sampling (EDM Heun, 64 steps = 127 evaluations, default model)\n")
        res = run({"threads": th, "batches": [1, 32], "min_objects": 8 if args.quick else 32}, kind="generation")
        if "error" in res:
            print(f"error: {res['error']}\n")
        else:
            print("| batch | seconds per object | objects per second |\n|---|---|---|")
            for B in ("1", "32"):
                print(f"| {B} | {res[B]:.4f} | {1 / res[B]:.1f} |")
            print(f"\n(device {res['device']}; decoding α → mesh is separate: see generate.py's generation.json)\n")
    print(f"load average at end {load_now()}")


if __name__ == "__main__":
    main()
