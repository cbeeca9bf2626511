"""generate.py's body: a trained run → sampled α → meshes, interpolations, or reconstructions.

mode=sample       num_samples EMA samples (EDM Heun, sampler.*), denormalised, decoded with
                  spodify.encoder.decode.decode_features → <out_dir>/sample_0000.obj …, alpha.npy,
                  gallery.png, generation.json (seconds per object: sampling and decoding)
mode=interpolate  two shapes of the artifact (ids, or indices into its fit shapes) →
                  interpolate_steps shapes between them, in the model's latent space
                  (PF-ODE inversion + slerp, interpolate_space=latent) or linearly in α
                  (interpolate_space=alpha) → interp_00.obj …, gallery.png (a strip)
mode=reconstruct  spodify.pipeline.reconstruct.run_reconstruct(cfg) (encoder round trip, no model)

The checkpoint (<run_dir>/checkpoints/last.ckpt, or ckpt=<file>) carries the EMA weights,
α_min/α_max, σ_data and the artifact's path and content hash; the artifact is loaded
from that path (or artifact_dir=…) and must have the same hash.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path
from typing import Any, Optional, Sequence

import numpy as np
import torch
from omegaconf import OmegaConf
from tqdm.auto import tqdm

from spodify.baselines import baseline_alpha
from spodify.data.meshio import save_mesh
from spodify.diffusion.generator import Generator, check_artifact_hash, last_checkpoint, sampler_kwargs
from spodify.encoder.artifact import SPLITS, SpectralArtifact
from spodify.encoder.decode import decode_features
from spodify.io import atomic_save_npy, atomic_write_json
from spodify.pipeline.mesh_sets import decoded_meshes
from spodify.pipeline.prepare import prepare_artifact, report_artifact_left_out
from spodify.validation import validate_config


def find_checkpoint(run_dir: Optional[str | Path], ckpt: Optional[str] = "last") -> Path:
    """<run_dir>/checkpoints/last.ckpt for ckpt="last", else ckpt itself (absolute or relative to run_dir)."""
    if ckpt and ckpt != "last":
        for cand in (Path(ckpt), Path(run_dir or ".") / ckpt):
            if cand.is_file():
                return cand
        raise FileNotFoundError(f"checkpoint {ckpt} not found")
    if run_dir is None:
        raise ValueError("generate.py needs run_dir=<a training run directory> (or ckpt=<file>)")
    path = last_checkpoint(run_dir)
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist: is {run_dir} a training run directory (outputs/train/<time>)?")
    return path


def load_artifact_for(info: dict, artifact_dir: Optional[str | Path] = None, ckpt_path: Optional[Path] = None) -> SpectralArtifact:
    """The artifact a checkpoint was trained on (or artifact_dir), after checking its content hash."""
    path = Path(artifact_dir) if artifact_dir else Path(info["artifact_dir"])
    if not path.exists() and artifact_dir is None:
        cfg = info.get("config") or {}
        if not cfg.get("data") or not cfg.get("encoder"):
            raise FileNotFoundError(f"the run's artifact {path} is gone; pass artifact_dir=<its new location>")


        print(f"[generate] artifact {path} is missing: rebuilding it from the run's data and encoder config")
        c = OmegaConf.create(cfg)
        path = Path(prepare_artifact(c.data, c.encoder, c.paths.cache_dir))
    artifact = SpectralArtifact.load(path)
    check_artifact_hash(info, path, artifact.content_hash, ckpt_path)

    report_artifact_left_out(artifact)  # the shapes this run never saw, and why
    return artifact


def load_model(
    ckpt_path: str | Path, device: str | torch.device = "auto", artifact_dir: Optional[str | Path] = None
) -> tuple[Generator, SpectralArtifact]:
    """A run's trained sampler (EMA network, α statistics; torch only, no Lightning) and its artifact."""
    ckpt_path = Path(ckpt_path)
    generator = Generator.from_checkpoint(ckpt_path, device)
    artifact = load_artifact_for(generator.info, artifact_dir, ckpt_path)
    return generator, artifact


def _decode(alpha: np.ndarray, artifact: SpectralArtifact, progress: bool) -> list:

    return decode_features(alpha, artifact, progress=progress)


def _write_meshes(meshes: Sequence, out_dir: Path, stem: str, fmt: str) -> list[Optional[str]]:
    return [_write_mesh(m, i, len(meshes), out_dir, stem, fmt) for i, m in enumerate(meshes)]


def _write_mesh(mesh, i: int, n: int, out_dir: Path, stem: str, fmt: str) -> Optional[str]:
    """<out_dir>/<stem>_<i>.<fmt> (atomic: temp file + rename), zero-padded for n meshes; None for an empty mesh."""
    if mesh is None or len(mesh.faces) == 0:
        return None
    width = max(4 if stem == "sample" else 2, len(str(n - 1)))
    return save_mesh(mesh, out_dir / f"{stem}_{i:0{width}d}.{fmt}").name


def _gallery(meshes: Sequence, path: Path, titles: Sequence[str], ncols: int) -> Optional[str]:
    try:
        from spodify.viz.render import render_meshes

        render_meshes(list(meshes), path, ncols=ncols, titles=list(titles))
        return path.name
    except Exception as e:  # noqa: BLE001 — a missing renderer must not lose the meshes
        print(f"[generate] gallery skipped: {type(e).__name__}: {e}")
        return None


def generate_samples(
    generator: Generator,
    artifact: SpectralArtifact,
    out_dir: str | Path,
    num_samples: int = 16,
    batch_size: int = 64,
    seed: int = 0,
    sampler: Optional[dict] = None,
    mesh_format: str = "obj",
    gallery_max: int = 16,
    decode: bool = True,
    progress: bool = True,
    category: Any = None,
) -> dict[str, Any]:
    """Sample α with the EMA network, decode, write meshes + gallery + generation.json; returns the JSON.

    category (a class-conditional run): a category name or index for every sample, a sequence of
    labels (one per sample), or None: labels drawn in the training data's proportions (seeded by
    `seed`); labels.npy and generation.json's `labels` / `categories` record them.
    generation.json's `samples_key` (`samples_key`) names what made the samples, so a reader can
    tell whether they are the ones it would draw (evaluate.py regenerates when it differs)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    kw = sampler_kwargs(sampler or {})
    labels = sample_labels(generator, num_samples, seed, category)
    key = samples_key(generator, num_samples, batch_size, seed, kw, labels)
    g = torch.Generator().manual_seed(int(seed))
    latents = torch.randn(num_samples, generator.d, generator=g)  # on the CPU: the same samples on any device
    chunks = []
    sync = torch.cuda.synchronize if generator.device.type == "cuda" else (lambda: None)
    t0 = time.perf_counter()
    starts = range(0, num_samples, batch_size)
    for a in tqdm(starts, desc="sampling", unit="batch", disable=not progress or len(starts) == 1):
        # One batch: show the sampler's per-step bar instead.
        chunk_labels = None if labels is None else labels[a : a + batch_size]
        chunks.append(generator.sample_alpha(latents[a : a + batch_size], progress=progress and len(starts) == 1,
                                             class_labels=chunk_labels, **kw))
    sync()
    t_sample = time.perf_counter() - t0
    alpha = np.concatenate(chunks) if chunks else np.zeros((0, generator.d))
    result: dict[str, Any] = {
        "samples_key": key,
        "weights_digest": generator.weights_digest(),
        "num_samples": int(num_samples),
        "batch_size": int(batch_size),
        "seed": int(seed),
        "sampler": kw or dict(generator.sampler),
        "guidance": generator.guidance,
        "guidance_interval": list(generator.guidance_interval),
        "device": str(generator.device),
        "sampling_seconds": t_sample,
        "sampling_seconds_per_object": t_sample / max(1, num_samples),
    }
    titles = None
    if labels is not None:  # a class-conditional run: which category each sample was asked for
        cats = generator.categories or [str(k) for k in range(generator.num_classes)]
        result.update(labels=labels.tolist(), categories=cats, guidance_mode=generator.guidance_mode,
                      category=None if category is None else str(category))
        atomic_save_npy(out_dir / "labels.npy", labels.numpy())
        titles = [f"{cats[int(k)]} {i}" for i, k in enumerate(labels.tolist())]
    return write_samples(alpha, artifact, out_dir, result, mesh_format, gallery_max, decode, progress, titles=titles)


def sample_labels(generator: Generator, n: int, seed: int, category: Any = None) -> Optional[torch.Tensor]:
    """The class labels of n samples of a conditional run (None for an unconditional one): one category
    (a name or an index) for all, a sequence of labels, or None: the mixture in the training proportions."""
    if not generator.num_classes:
        if category is not None:
            raise ValueError(f"category={category} needs a class-conditional run (this one was trained without labels)")
        return None
    if category is None:
        return generator.mixture_labels(n, seed)
    if isinstance(category, (int, str)):
        return torch.full((int(n),), generator.category_index(category), dtype=torch.long)
    labels = torch.as_tensor(list(category), dtype=torch.long)
    if labels.numel() != n:
        raise ValueError(f"{labels.numel()} labels for {n} samples")
    return labels


def samples_key(generator: Generator, num_samples: int, batch_size: int, seed: int, sampler: Optional[dict] = None,
                labels: Optional[torch.Tensor] = None) -> str:
    """sha256 (hex, 16 chars) of what makes a set of samples: the generator's weights and α statistics
    (`Generator.weights_digest`), the count, batch size and seed of the latents, every sampler setting
    (the run's defaults with `sampler` over them) and the guidance weight and σ interval; for a
    class-conditional run also the labels and the guidance mode (an unconditional run's key is as before)."""
    settings = dict(generator.sampler, **sampler_kwargs(sampler or {}))
    record = {
        "weights": generator.weights_digest(),
        "num_samples": int(num_samples),
        "batch_size": int(batch_size),
        "seed": int(seed),
        "sampler": {k: float(v) for k, v in sorted(settings.items())},
        "guidance": float(generator.guidance),
        "guidance_interval": [float(v) for v in generator.guidance_interval],
    }
    if labels is not None:
        record["labels"] = hashlib.sha256(np.asarray(labels, dtype=np.int64).tobytes()).hexdigest()[:16]
        record["guidance_mode"] = generator.guidance_mode
    return hashlib.sha256(json.dumps(record, sort_keys=True, allow_nan=True).encode()).hexdigest()[:16]


def write_samples(
    alpha: np.ndarray,
    artifact: SpectralArtifact,
    out_dir: str | Path,
    result: dict[str, Any],
    mesh_format: str = "obj",
    gallery_max: int = 16,
    decode: bool = True,
    progress: bool = True,
    titles: Optional[Sequence[str]] = None,
) -> dict[str, Any]:
    """Sampled α (n, d) → alpha.npy, decoded meshes sample_XXXX.<fmt>, gallery.png and
    generation.json (`result` plus decoding facts); returns the JSON. titles: the gallery's captions
    (default "sample i")."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    num_samples = len(alpha)
    atomic_save_npy(out_dir / "alpha.npy", alpha)
    if decode:
        # decoded a batch at a time and written as they come: 1000 samples at 256³ are ~10 GB of meshes
        meshes = iter(decoded_meshes(alpha, artifact))
        files, shown, t_decode = [], [], 0.0
        for i in tqdm(range(num_samples), desc="decode", unit="mesh", disable=not progress):
            t0 = time.perf_counter()
            mesh = next(meshes)
            t_decode += time.perf_counter() - t0  # decoding alone, as before: not the file writes
            files.append(_write_mesh(mesh, i, num_samples, out_dir, "sample", mesh_format))
            if i < gallery_max:
                shown.append(mesh)
        result.update(
            decoding_seconds=t_decode,
            decoding_seconds_per_object=t_decode / max(1, num_samples),
            num_valid=sum(f is not None for f in files),
            meshes=files,
            gallery=_gallery(shown, out_dir / "gallery.png",
                             [titles[i] if titles is not None else f"sample {i}" for i in range(len(shown))], 4)
            if shown else None,
        )
        result["seconds_per_object"] = result["sampling_seconds_per_object"] + result["decoding_seconds_per_object"]
    atomic_write_json(out_dir / "generation.json", result, strict=True)
    return result


def generate_baseline(cfg) -> Path:
    """generate.py baseline=gaussian|oracle: α from a baseline of the training rows
    (spodify.baselines) instead of a model, decoded and written like model samples.

    With run_dir: that run's artifact, d and training rows; otherwise the artifact of
    data + encoder (built if needed) at d.
    """
    if cfg.run_dir:
        generator, artifact = load_model(find_checkpoint(cfg.run_dir, cfg.get("ckpt", "last")), "cpu", cfg.get("artifact_dir"))
        d, projected = generator.d, generator.trains_on_projected
    else:

        art_dir = cfg.get("artifact_dir") or prepare_artifact(cfg.data, cfg.encoder, cfg.paths.cache_dir, progress=cfg.get("progress", True))
        artifact, d, projected = SpectralArtifact.load(art_dir), int(cfg.d), False
    train_alpha, _ = artifact.training_rows(d, include_projected=projected)
    t0 = time.perf_counter()
    alpha = baseline_alpha(cfg.baseline, train_alpha, cfg.num_samples, seed=cfg.seed)
    t_sample = time.perf_counter() - t0
    out_dir = Path(cfg.out_dir) if cfg.out_dir else (Path(cfg.run_dir) if cfg.run_dir else Path("outputs")) / f"baseline_{cfg.baseline}"
    result = {"baseline": cfg.baseline, "num_samples": int(cfg.num_samples), "seed": int(cfg.seed), "d": d,
              "artifact": str(artifact.root), "num_training_rows": int(len(train_alpha)), "device": "cpu",
              "sampling_seconds": t_sample, "sampling_seconds_per_object": t_sample / max(1, cfg.num_samples)}
    res = write_samples(alpha, artifact, out_dir, result, cfg.mesh_format, cfg.gallery_max, progress=cfg.get("progress", True))
    print(f"[generate] baseline {cfg.baseline}: {res.get('num_valid', '?')}/{res['num_samples']} meshes in {out_dir}")
    return out_dir


def resolve_shape(artifact: SpectralArtifact, key: str | int) -> tuple[str, np.ndarray]:
    """A shape's (id, α (r,)) by id (of any split) or by integer index into the fit shapes."""
    key = str(key)
    for split in SPLITS:
        alpha, ids = artifact.rows(split)
        if key in ids:
            return key, alpha[ids.index(key)]
    if key.lstrip("-").isdigit():
        i = int(key)
        if -len(artifact.ids) <= i < len(artifact.ids):
            return artifact.ids[i], artifact.features[i]
    raise KeyError(f"{key!r} is neither a shape id of the artifact {artifact.root} nor an index below {len(artifact.ids)}")


def slerp(z0: torch.Tensor, z1: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Spherical interpolation of two latents (d,) at t (k,) → (k, d)."""
    omega = torch.arccos(torch.clamp(torch.dot(z0 / z0.norm(), z1 / z1.norm()), -1.0, 1.0))
    if omega.abs() < 1e-6:
        return (1 - t)[:, None] * z0 + t[:, None] * z1
    return (torch.sin((1 - t) * omega)[:, None] * z0 + torch.sin(t * omega)[:, None] * z1) / torch.sin(omega)


def interpolate(
    generator: Generator,
    artifact: SpectralArtifact,
    keys: Sequence[str | int],
    out_dir: str | Path,
    steps: int = 8,
    space: str = "latent",
    sampler: Optional[dict] = None,
    mesh_format: str = "obj",
    progress: bool = True,
    gallery: bool = True,
) -> dict[str, Any]:
    """`steps` shapes from keys[0] to keys[1] (inclusive), decoded and written with a strip picture."""
    if len(keys) != 2:
        raise ValueError(f"interpolate_ids needs exactly two shape ids or indices, got {list(keys)}")
    if steps < 2:
        raise ValueError("interpolate_steps must be >= 2")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (id0, a0), (id1, a1) = (resolve_shape(artifact, k) for k in keys)
    d = generator.d
    ends = np.stack([a0[:d], a1[:d]])
    t = torch.linspace(0, 1, steps, dtype=torch.float64)
    if space == "alpha":
        alpha = (1 - t.numpy())[:, None] * ends[0] + t.numpy()[:, None] * ends[1]
    elif space == "latent":
        kw = sampler_kwargs(sampler or {})
        z = generator.invert_alpha(ends, progress=progress, **kw)
        zs = slerp(z[0], z[1], t)
        alpha = generator.sample_alpha(zs.float(), progress=progress, **kw)
    else:
        raise ValueError(f"interpolate_space must be 'latent' or 'alpha', got {space!r}")
    meshes = _decode(alpha, artifact, progress)
    files = _write_meshes(meshes, out_dir, "interp", mesh_format)
    titles = [f"t={float(x):.2f}" for x in t]
    titles[0], titles[-1] = str(id0), str(id1)
    result = {
        "endpoints": [id0, id1],
        "space": space,
        "steps": steps,
        "meshes": files,
        "gallery": _gallery(meshes, out_dir / "gallery.png", titles, ncols=steps) if gallery else None,
    }
    atomic_save_npy(out_dir / "alpha.npy", alpha)
    atomic_write_json(out_dir / "interpolation.json", result, sort_keys=False, strict=True)
    return result


def run_generate(cfg) -> Path:
    """generate.py: dispatch on cfg.mode; returns the output directory."""
    validate_config(cfg, "generate")
    mode = cfg.mode
    if cfg.get("baseline"):
        if mode != "sample":
            raise ValueError(f"baseline={cfg.baseline} draws samples: it goes with mode=sample, not mode={mode}")
        return generate_baseline(cfg)
    if mode == "reconstruct":
        from spodify.pipeline.reconstruct import run_reconstruct

        return run_reconstruct(cfg)
    if mode not in ("sample", "interpolate"):
        raise ValueError(f"mode must be sample, interpolate or reconstruct, got {mode!r}")
    ckpt = find_checkpoint(cfg.run_dir, cfg.get("ckpt", "last"))
    generator, artifact = load_model(ckpt, cfg.device, cfg.get("artifact_dir"))
    generator.set_guidance(cfg.get("guidance"), cfg.get("guidance_interval"), cfg.get("guidance_mode"))
    run_dir = Path(cfg.run_dir) if cfg.run_dir else ckpt.parent.parent
    sampler = dict(cfg.sampler)
    if mode == "sample":
        category = cfg.get("category")
        # one folder per category asked for: samples/ stays the mixture evaluate.py draws
        out_dir = Path(cfg.out_dir) if cfg.out_dir else run_dir / ("samples" if category is None else f"samples_{category}")
        res = generate_samples(generator, artifact, out_dir, cfg.num_samples, cfg.batch_size, cfg.seed, sampler,
                               cfg.mesh_format, cfg.gallery_max, progress=cfg.get("progress", True), category=category)
        print(f"[generate] {res.get('num_valid', '?')}/{res['num_samples']} meshes in {out_dir}")
        print(f"[generate] seconds per object: sampling {res['sampling_seconds_per_object']:.4f} s "
              f"({sampler.get('num_steps')} steps, batch {cfg.batch_size}, {res['device']}), "
              f"decoding {res.get('decoding_seconds_per_object', float('nan')):.4f} s")
        return out_dir
    out_dir = Path(cfg.out_dir) if cfg.out_dir else run_dir / "interpolations"
    keys = list(cfg.interpolate_ids) or ["0", "1"]
    res = interpolate(generator, artifact, keys, out_dir, cfg.interpolate_steps, cfg.get("interpolate_space", "latent"),
                      sampler, cfg.mesh_format, progress=cfg.get("progress", True), gallery=cfg.gallery_max > 0)
    print(f"[generate] interpolation {res['endpoints'][0]} → {res['endpoints'][1]} ({res['space']}): {out_dir}")
    return out_dir


__all__ = [
    "find_checkpoint",
    "load_model",
    "load_artifact_for",
    "generate_samples",
    "generate_baseline",
    "write_samples",
    "sample_labels",
    "interpolate",
    "resolve_shape",
    "slerp",
    "run_generate",
]
