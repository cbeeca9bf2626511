"""Training-time previews: EMA samples → meshes → TensorBoard image, meshes and a quick metric.

Every `every_n_steps` optimiser steps: sample `num_samples` α with the EMA network
(fixed latents, so previews are comparable across steps), decode them with
`spodify.encoder.decode.decode_features`, render a grid with `spodify.viz.render.render_meshes`
(TensorBoard image `preview/samples` and `<run_dir>/previews/step_XXXXXXX.png`), add
the first `num_meshes` as TensorBoard meshes, and log

  preview/valid_fraction   share of samples with a surface
  preview/chamfer_nn       mean over samples of the PointFlow Chamfer distance to the
                           nearest held-out shape (held-out α decoded through the basis)
  preview/seconds          time spent on this preview

Any missing optional piece (decoder, renderer, metrics, TensorBoard) is skipped with a
single warning; a preview never stops training.
"""

from __future__ import annotations

import time
import warnings
from pathlib import Path
from typing import Any, Optional

import lightning.pytorch as pl
import numpy as np
import torch

from spodify.encoder import decode
from spodify.metrics.chamfer import pairwise_chamfer
from spodify.metrics.pointclouds import meshes_to_pointclouds


class PreviewCallback(pl.Callback):
    def __init__(
        self,
        every_n_steps: int = 2000,
        num_samples: int = 8,
        sampler_steps: int = 32,
        num_meshes: int = 2,
        num_points: int = 2048,
        num_references: int = 64,
        out_dir: str | Path | None = None,
        seed: int = 0,
    ) -> None:
        super().__init__()
        self.every_n_steps, self.num_samples, self.sampler_steps = int(every_n_steps), int(num_samples), int(sampler_steps)
        self.num_meshes, self.num_points, self.num_references = int(num_meshes), int(num_points), int(num_references)
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.seed = seed
        self._refs: Optional[np.ndarray] = None
        self._warned: set[str] = set()
        self.last: dict[str, Any] = {}

    def _warn(self, what: str, err: BaseException) -> None:
        if what not in self._warned:
            self._warned.add(what)
            warnings.warn(f"preview: {what} skipped ({type(err).__name__}: {err})", stacklevel=2)

    def on_train_batch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule, outputs, batch, batch_idx: int) -> None:
        step = trainer.global_step
        if self.every_n_steps > 0 and step > 0 and step % self.every_n_steps == 0 and trainer.is_global_zero:
            self.preview(trainer, pl_module, step)

    @torch.no_grad()
    def preview(self, trainer: pl.Trainer, pl_module, step: int) -> dict[str, Any]:
        t0 = time.perf_counter()
        g = torch.Generator().manual_seed(self.seed)
        latents = torch.randn(self.num_samples, pl_module.d, generator=g)
        alpha = pl_module.sample_alpha(latents, num_steps=self.sampler_steps)
        metrics: dict[str, float] = {}
        dm = trainer.datamodule
        try:
            meshes = decode.decode_features(alpha, dm.artifact, progress=False)
        except Exception as e:  # noqa: BLE001 — the decoder is optional during training
            self._warn("decoding", e)
            return {}
        valid = [m for m in meshes if m is not None and len(m.faces) > 0]
        metrics["preview/valid_fraction"] = len(valid) / max(1, len(meshes))
        writer = getattr(trainer.logger, "experiment", None) if trainer.logger is not None else None
        self._images(meshes, writer, step)
        if writer is not None and hasattr(writer, "add_mesh"):
            for k, m in enumerate(valid[: self.num_meshes]):
                try:
                    v = torch.as_tensor(np.asarray(m.vertices, dtype=np.float32))[None]
                    f = torch.as_tensor(np.asarray(m.faces, dtype=np.int32))[None]
                    writer.add_mesh(f"preview/mesh_{k}", vertices=v, faces=f, global_step=step)
                except Exception as e:  # noqa: BLE001
                    self._warn("add_mesh", e)
        chamfer = self._chamfer(valid, dm)
        if chamfer is not None:
            metrics["preview/chamfer_nn"] = chamfer
        metrics["preview/seconds"] = time.perf_counter() - t0
        if trainer.logger is not None:
            trainer.logger.log_metrics(metrics, step=step)
        self.last = dict(metrics, step=step, meshes=meshes)
        return metrics

    def _images(self, meshes, writer, step: int) -> None:
        try:
            from spodify.viz.render import render_meshes

            path = self.out_dir / f"step_{step:07d}.png" if self.out_dir is not None else None
            if path is not None:
                path.parent.mkdir(parents=True, exist_ok=True)
            image = render_meshes(meshes, path, ncols=4, titles=[f"sample {i}" for i in range(len(meshes))], image_size=192)
        except Exception as e:  # noqa: BLE001 — rendering needs pyvista/VTK off-screen
            self._warn("rendering", e)
            return
        if writer is not None and hasattr(writer, "add_image"):
            writer.add_image("preview/samples", image, global_step=step, dataformats="HWC")

    def _references(self, dm) -> Optional[np.ndarray]:
        """Point clouds of (up to num_references) validation shapes decoded from their α, cached
        (the fit shapes when the artifact has no validation split)."""
        if self._refs is None:
            art = dm.artifact
            ho = art.rows("validation", dm.d)[0][: self.num_references]
            if ho.shape[0] == 0:
                ho = art.features[: self.num_references, : dm.d]
            refs = [m for m in decode.decode_features(ho, art, progress=False) if m is not None and len(m.faces) > 0]
            if not refs:
                return None
            self._refs = meshes_to_pointclouds(refs, self.num_points, seed=1, normalization=None, progress=False)
        return self._refs

    def _chamfer(self, valid, dm) -> Optional[float]:
        if not valid:
            return None
        try:
            refs = self._references(dm)
            if refs is None:
                return None
            pcs = meshes_to_pointclouds(valid, self.num_points, seed=2, normalization=None, progress=False)
            D = pairwise_chamfer(pcs, refs, progress=False, device="cpu")
            return float(D.min(axis=1).mean())
        except Exception as e:  # noqa: BLE001
            self._warn("chamfer metric", e)
            return None


__all__ = ["PreviewCallback"]
