"""LightningDataModule over a spectral artifact: α (n, r) → truncated to d → α̂ ∈ [-3, 3].

The whole data set is tiny (1000 × 512 floats = 2 MB), so by default it lives on the
training device as one tensor and batches are drawn by indexing a per-epoch random
permutation (`DeviceBatches`): no DataLoader, no workers, no Python collation, no
host-to-device copy per step. `on_device=False` serves the same batches through a
torch DataLoader instead (for comparison; see benchmarks/train.py).

Validation uses the held-out shapes' α (projected through the basis by the encoder),
normalised with the training statistics.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Iterator, Optional

import lightning.pytorch as pl
import numpy as np
import torch
from torch import Tensor
from torch.utils.data import DataLoader, TensorDataset

from spodify.config import ALPHA_NORMALIZATIONS, TRAIN_ROWS
from spodify.diffusion.normalize import AlphaNormalizer
from spodify.encoder.artifact import SpectralArtifact


class DeviceBatches:
    """Batches of rows of `data` (n, d), indexed on data's device.

    shuffle: a new random permutation every epoch (seed + epoch), else in order.
    drop_last: drop the last partial batch (only when n ≥ batch_size). Lightning calls
    `sampler.set_epoch(epoch)` before each epoch, and `state_dict`/`load_state_dict`
    let a mid-epoch resume continue with the next batch of the same permutations.

    Under DDP (`world_size` > 1, the same `seed` on every rank) every rank draws the
    same permutation and takes its shard `perm[rank::world_size]`, cut to n // world_size
    rows so all ranks serve the same number of batches (DistributedSampler's scheme):
    one optimiser step sees world_size · batch_size distinct rows. world_size = 1 is
    the single-device order exactly.
    """

    def __init__(
        self, data: Tensor, batch_size: int, shuffle: bool = True, drop_last: bool = True, seed: int = 0, min_batches: int = 1,
        rank: int = 0, world_size: int = 1, labels: Optional[Tensor] = None,
    ) -> None:
        self.data, self.batch_size, self.shuffle, self.seed = data, int(batch_size), shuffle, int(seed)
        if labels is not None and labels.shape[0] != data.shape[0]:
            raise ValueError(f"{labels.shape[0]} labels for {data.shape[0]} rows")
        self.labels = labels  # with labels, each batch is (rows, their labels): the same indices, no extra randomness
        self.rank, self.world_size = int(rank), max(1, int(world_size))
        if not 0 <= self.rank < self.world_size:
            raise ValueError(f"rank {rank} outside 0..{self.world_size - 1}")
        self.num_rows = data.shape[0] // self.world_size if self.world_size > 1 else data.shape[0]
        if self.num_rows < 1:
            raise ValueError(f"{data.shape[0]} rows cannot be shared among {self.world_size} ranks")
        self.drop_last = drop_last and self.num_rows >= batch_size
        # One Lightning "epoch" spans several passes over the data when the data set is
        # small (300 shapes = 9 batches): Lightning's per-epoch overhead otherwise
        # dominates the step time (docs/performance.md).
        self.passes = max(1, math.ceil(int(min_batches) / max(1, self._batches_per_pass())))
        self.epoch = 0
        self.sampler = self  # found by Lightning's _set_sampler_epoch
        self.batch_sampler = None
        self._position = (0, 0)  # (epoch, batches served in it)
        self._resume: tuple[int, int] | None = None

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def _batches_per_pass(self) -> int:
        n = self.num_rows
        return n // self.batch_size if self.drop_last else math.ceil(n / self.batch_size)

    def __len__(self) -> int:
        return self._batches_per_pass() * self.passes

    def state_dict(self) -> dict:
        epoch, served = self._position
        return {"epoch": epoch, "batches": served}

    def load_state_dict(self, state: dict) -> None:
        self._resume = (int(state["epoch"]), int(state["batches"]))

    def _order(self, epoch: int, p: int) -> Tensor:
        """Row indices of pass p of an epoch on this rank: (num_rows,)."""
        n = self.data.shape[0]
        if not self.shuffle:
            order = torch.arange(n, device=self.data.device)
        else:
            g = torch.Generator(device=self.data.device).manual_seed(self.seed + epoch * self.passes + p)
            order = torch.randperm(n, device=self.data.device, generator=g)
        if self.world_size > 1:
            order = order[self.rank :: self.world_size][: self.num_rows]
        return order

    def __iter__(self) -> Iterator[Tensor]:
        epoch, per_pass = self.epoch, self._batches_per_pass()
        start = 0
        if self._resume is not None:
            start = self._resume[1] if self._resume[0] == epoch else 0
            self._resume = None
        self.epoch += 1
        order = None
        for j in range(start, len(self)):
            p, k = divmod(j, per_pass)
            if order is None or k == 0:
                order = self._order(epoch, p)
            self._position = (epoch, j + 1)
            idx = order[k * self.batch_size : (k + 1) * self.batch_size]
            if self.labels is None:
                yield self.data.index_select(0, idx)
            else:
                yield self.data.index_select(0, idx), self.labels.index_select(0, idx)


class SpectralDataModule(pl.LightningDataModule):
    """Spectral features of one artifact, truncated to d and normalised.

    artifact_dir: an existing artifact; otherwise `prepare_data` builds (or reuses) the
    one for data_cfg + encoder_cfg in cache_dir via `spodify.pipeline.prepare.prepare_artifact`.
    train_rows: "fit" trains on the basis's fit shapes; "all" also on the shapes the basis
    was not fitted on (data.select=random|cluster) projected onto it, α = C V_d. Validation
    rows are the held-out shapes only.
    After `setup()`: `artifact`, `normalizer` (α_min, α_max), `sigma_data` (std of all
    entries of the training α̂), `train_alpha` (n, d) and `val_alpha` (n_ho, d) float32, and their
    category labels `train_labels`, `val_labels` (int64, indices into `categories`; all 0 for an
    artifact with one category). Every batch is (α̂ (B, d), labels (B,)).
    """

    def __init__(
        self,
        d: int,
        batch_size: int = 32,
        artifact_dir: str | Path | None = None,
        data_cfg=None,
        encoder_cfg=None,
        cache_dir: str | Path = ".cache",
        on_device: bool = True,
        num_workers: int = 0,
        seed: int = 0,
        val_batch_size: int = 1024,
        progress: bool = True,
        train_rows: str = "fit",
        alpha_normalization: str = "minmax",
    ) -> None:
        super().__init__()
        if artifact_dir is None and (data_cfg is None or encoder_cfg is None):
            raise ValueError("SpectralDataModule needs artifact_dir, or data_cfg and encoder_cfg to build one")
        self.d, self.batch_size, self.val_batch_size = int(d), int(batch_size), int(val_batch_size)
        self.artifact_dir = Path(artifact_dir) if artifact_dir is not None else None
        self._artifact_given = artifact_dir is not None  # else prepare_artifact reports what it left out
        self.data_cfg, self.encoder_cfg, self.cache_dir = data_cfg, encoder_cfg, cache_dir
        self.on_device, self.num_workers, self.seed, self.progress = on_device, num_workers, seed, progress
        if train_rows not in TRAIN_ROWS:
            raise ValueError(f"train_rows must be one of {TRAIN_ROWS}, got {train_rows!r}")
        self.train_rows = train_rows
        if alpha_normalization not in ALPHA_NORMALIZATIONS:
            raise ValueError(f"alpha_normalization must be one of {ALPHA_NORMALIZATIONS}, got {alpha_normalization!r}")
        self.alpha_normalization = alpha_normalization
        self.artifact: Optional[SpectralArtifact] = None

    # --------------------------------------------------------------------- Lightning hooks

    def prepare_data(self) -> None:
        if self.artifact_dir is None:
            from spodify.pipeline.prepare import check_d_fits, prepare_artifact

            check_d_fits(self.d, self.data_cfg, self.encoder_cfg)  # before minutes of encoding, not after
            self.artifact_dir = Path(prepare_artifact(self.data_cfg, self.encoder_cfg, self.cache_dir, progress=self.progress))

    def setup(self, stage: str | None = None) -> None:
        if self.artifact is not None:
            return
        if self.artifact_dir is None:  # another process ran prepare_data: the artifact is cached by then
            self.prepare_data()
        self.artifact = SpectralArtifact.load(self.artifact_dir)
        if self._artifact_given:
            from spodify.pipeline.prepare import report_artifact_left_out

            report_artifact_left_out(self.artifact)
        if self.d > self.artifact.rank:
            raise ValueError(
                f"d={self.d} exceeds the rank {self.artifact.rank} of the artifact at {self.artifact_dir} "
                f"({len(self.artifact.ids)} shapes fitted): choose d <= {self.artifact.rank} or fit more shapes"
            )
        alpha, _ = self.artifact.training_rows(self.d, include_projected=self.train_rows == "all")
        train_labels = torch.as_tensor(self.artifact.training_labels(include_projected=self.train_rows == "all"), dtype=torch.int64)
        val_labels = torch.as_tensor(self.artifact.labels("validation"), dtype=torch.int64)
        self.normalizer = AlphaNormalizer.fit(alpha, kind=self.alpha_normalization)
        train = torch.as_tensor(self.normalizer.normalize(alpha), dtype=torch.float32)
        validation, _ = self.artifact.rows("validation", self.d)  # in neither the basis nor training
        val = torch.as_tensor(self.normalizer.normalize(validation), dtype=torch.float32)
        self.sigma_data = float(train.double().std())
        device = self._device()
        self.train_alpha = train.to(device) if self.on_device else train
        self.val_alpha = val.to(device) if self.on_device else val
        self.train_labels = train_labels.to(device) if self.on_device else train_labels
        self.val_labels = val_labels.to(device) if self.on_device else val_labels

    @property
    def categories(self) -> list[str]:
        """The artifact's category names, in label order (one implicit category for a single-family artifact)."""
        assert self.artifact is not None, "call setup() first"
        return self.artifact.categories

    def label_info(self) -> dict:
        """What a checkpoint keeps about the labels: the category names and each one's number of
        training rows (the proportions `category=null` samples the mixture in)."""
        counts = torch.bincount(self.train_labels.cpu(), minlength=len(self.categories)).tolist()
        return {"categories": list(self.categories), "category_counts": [int(c) for c in counts]}

    def _device(self) -> torch.device:
        trainer = getattr(self, "trainer", None)
        return trainer.strategy.root_device if trainer is not None else torch.device("cpu")

    def _rank_seed(self) -> int:
        trainer = getattr(self, "trainer", None)
        return self.seed + 1_000_003 * (trainer.global_rank if trainer is not None else 0)

    def _ranks(self) -> tuple[int, int]:
        """(global rank, world size) of the trainer, (0, 1) without one."""
        trainer = getattr(self, "trainer", None)
        return (int(trainer.global_rank), int(trainer.world_size)) if trainer is not None else (0, 1)

    def train_dataloader(self):
        """On-device batches: under DDP a shard of one shared permutation per rank (see DeviceBatches).
        The DataLoader path: Lightning swaps in a DistributedSampler under DDP (seed from seed_everything)."""
        if self.on_device:
            rank, world = self._ranks()
            return DeviceBatches(self.train_alpha, self.batch_size, shuffle=True, seed=self.seed, min_batches=1000,
                                 rank=rank, world_size=world, labels=self.train_labels)
        drop = self.train_alpha.shape[0] >= self.batch_size
        g = torch.Generator().manual_seed(self._rank_seed())
        return DataLoader(
            TensorDataset(self.train_alpha, self.train_labels),
            batch_size=self.batch_size,
            shuffle=True,
            drop_last=drop,
            num_workers=self.num_workers,
            generator=g,
            persistent_workers=self.num_workers > 0,
        )

    def val_dataloader(self):
        if self.val_alpha.shape[0] == 0:
            return []
        if self.on_device:
            return DeviceBatches(self.val_alpha, self.val_batch_size, shuffle=False, drop_last=False, labels=self.val_labels)
        return DataLoader(TensorDataset(self.val_alpha, self.val_labels), batch_size=self.val_batch_size, shuffle=False)

    # --------------------------------------------------------------------- facts for the module

    @property
    def num_coefficients(self) -> int:
        """m, the number of low-pass DWT coefficients per shape."""
        assert self.artifact is not None, "call setup() first"
        return self.artifact.num_coefficients

    def basis(self) -> np.ndarray:
        """V_d (m, d) float32 memory map (only needed for basis_mode=materialize)."""
        assert self.artifact is not None, "call setup() first"
        return self.artifact.basis(self.d)

    def basis_tensor(self, block_rows: int = 1 << 15) -> Tensor:
        """V_d (m, d) as a float32 CPU tensor, read from basis.npy in row blocks.

        Plain reads instead of the memory map: touched memmap pages would count
        toward the process' memory until unmapped, doubling the peak for a 4.5 GB basis.
        """
        assert self.artifact is not None, "call setup() first"
        path = Path(self.artifact.root) / "basis.npy"
        with open(path, "rb") as f:
            version = np.lib.format.read_magic(f)
            read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
            (m, r), fortran, dtype = read_header(f)
            if fortran or dtype != np.float32:
                return torch.from_numpy(np.array(self.basis(), dtype=np.float32))
            out = torch.empty(m, self.d, dtype=torch.float32)
            buf = np.empty((block_rows, r), dtype=np.float32)
            for a in range(0, m, block_rows):
                n = min(block_rows, m - a)
                f.readinto(memoryview(buf[:n]).cast("B"))
                out[a : a + n] = torch.from_numpy(buf[:n, : self.d])
        return out


__all__ = ["DeviceBatches", "SpectralDataModule"]
