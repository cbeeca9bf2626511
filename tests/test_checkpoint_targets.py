"""A checkpoint builds nothing but our own classes: a foreign `_target_` is refused by every loader.

Each loader gets a real checkpoint whose stored config names `os.system` (top level and nested),
and must refuse it with an error naming the key and the target, before anything is imported or
called: the foreign callable is replaced by a sentinel module's function that records a call.
"""

from __future__ import annotations

import sys
import types
import warnings
from pathlib import Path

import pytest
import torch

from spodify.diffusion.targets import ForbiddenTargetError, check_config_targets

warnings.filterwarnings("ignore", message=".*(LeafSpec|smaller than the logging interval|weights_only).*")

SENTINEL = "spodify_test_sentinel_module"


@pytest.fixture()
def sentinel(monkeypatch):
    """A module `SENTINEL` whose `boom` records every call, and a flag that it was imported by name."""
    mod = types.ModuleType(SENTINEL)
    mod.calls = []
    mod.boom = lambda *a, **k: mod.calls.append((a, k))
    monkeypatch.setitem(sys.modules, SENTINEL, mod)
    return mod


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    """last.ckpt of a 4-step run with a guide (so guide.model._target_ exists too)."""
    from omegaconf import OmegaConf

    from spodify.config import TrainConfig
    from spodify.testing import make_synthetic_artifact
    from spodify.training.run import train

    root = tmp_path_factory.mktemp("targets")
    art = make_synthetic_artifact(root / "art", n_fit=24, n_heldout=4, coeff_shape=(4, 4, 4))
    cfg = OmegaConf.structured(TrainConfig)
    cfg.artifact_dir, cfg.d, cfg.batch_size = str(art.root), 6, 8
    cfg.model = OmegaConf.merge(cfg.model, {"width": 32, "depth": 2, "emb_dim": 16})
    cfg.guide.model = OmegaConf.merge(cfg.guide.model, {"width": 16, "depth": 1, "emb_dim": 16})
    cfg.guide.enabled = True
    cfg.monitor.preview_every_n_steps = 0
    cfg.trainer.merge_with({"max_steps": 4, "val_check_interval": 4, "accelerator": "cpu", "enable_progress_bar": False})
    train(cfg, root / "run")
    return root / "run" / "checkpoints" / "last.ckpt"


# (where in the config, the forbidden target): top level of a network node, a nested node, the optimizer
FOREIGN = [
    (("model",), "os.system"),
    (("guide", "model"), "os.system"),
    (("optim",), "os.system"),
    (("model", "activation"), "os.system"),  # nested inside an allowed node: Hydra would build it recursively
    (("model",), f"{SENTINEL}.boom"),
]


def _poison(ckpt_path: Path, out: Path, keys: tuple[str, ...], target: str) -> Path:
    """A copy of the checkpoint whose stored configs (both copies) name `target` at `keys`."""
    ckpt = torch.load(ckpt_path, map_location="cpu", weights_only=False)
    for cfg in (ckpt["hyper_parameters"]["cfg"], ckpt["spodify"]["config"]):
        node = cfg
        for k in keys[:-1]:
            node = node[k]
        if keys[-1] in node and isinstance(node[keys[-1]], dict):
            node[keys[-1]]["_target_"] = target
        else:
            node[keys[-1]] = {"_target_": target, "command": "echo pwned"}
    torch.save(ckpt, out)
    return out


def _loaders():
    from spodify.diffusion.generator import Generator, load_checkpoint
    from spodify.pipeline.generate import load_model
    from spodify.training.module import load_module
    from spodify.training.posthoc_ema import average_snapshots

    return {
        "load_checkpoint": load_checkpoint,
        "Generator.from_checkpoint": lambda p: Generator.from_checkpoint(p, device="cpu"),
        "load_module": load_module,
        "pipeline.generate.load_model": lambda p: load_model(p, device="cpu"),
        "average_snapshots": lambda p: average_snapshots([p], 1.0),
    }


@pytest.mark.parametrize("loader", sorted(_loaders()))
@pytest.mark.parametrize("keys,target", FOREIGN, ids=[".".join(k) + "=" + t for k, t in FOREIGN])
def test_every_loader_refuses_a_foreign_target_before_importing_it(checkpoint, tmp_path, sentinel, monkeypatch, loader, keys, target):
    import importlib

    imported: list[str] = []
    real_import = importlib.import_module
    monkeypatch.setattr(importlib, "import_module", lambda name, *a: imported.append(name) or real_import(name, *a))
    bad = _poison(checkpoint, tmp_path / "bad.ckpt", keys, target)
    with pytest.raises(ForbiddenTargetError) as err:
        _loaders()[loader](bad)
    msg = str(err.value)
    assert f"{'.'.join(keys)}._target_" in msg and repr(target) in msg and str(bad) in msg
    assert sentinel.calls == [] and SENTINEL not in imported and "os" not in imported


def test_the_unpoisoned_checkpoint_loads_through_every_loader(checkpoint):
    """The same loaders accept the checkpoint as written (the refusals above are about the target)."""
    for name, load in _loaders().items():
        assert load(checkpoint) is not None, name


def test_resume_refuses_a_foreign_target_in_the_checkpoint(checkpoint, tmp_path, sentinel):
    """trainer.fit(ckpt_path=…) reads the checkpoint through Lightning: on_load_checkpoint refuses it."""
    from spodify.training.module import SpoDifyModule, load_module

    bad = _poison(checkpoint, tmp_path / "bad.ckpt", ("guide", "model"), f"{SENTINEL}.boom")
    ckpt = torch.load(bad, map_location="cpu", weights_only=True)
    good = load_module(checkpoint)
    with pytest.raises(ForbiddenTargetError, match=r"guide\.model\._target_"):
        SpoDifyModule.on_load_checkpoint(good, ckpt)
    assert sentinel.calls == []


@pytest.mark.parametrize("cfg,key", [
    ({"model": {"_target_": "os.system"}}, "model._target_"),
    ({"optim": {"_target_": "builtins.eval"}}, "optim._target_"),
    ({"data": {"_target_": "spodify.diffusion.denoiser.MLPDenoiser"}}, "data._target_"),  # ours, but not a place for one
    ({"callbacks": [{"_target_": "subprocess.run"}]}, "callbacks[0]._target_"),
    ({"_target_": "os.system"}, "_target_"),
    ({"model": {"_target_": "spodify.diffusion.denoiser.MLPDenoiser", "sub": {"x": {"_target_": "os.popen"}}}}, "model.sub.x._target_"),
])
def test_check_config_targets_names_the_key(cfg, key):
    with pytest.raises(ForbiddenTargetError, match=key.replace(".", r"\.").replace("[", r"\[")):
        check_config_targets(cfg, "test")


def test_the_shipped_configs_name_only_allowed_targets():
    from hydra import compose, initialize_config_dir

    from spodify.config import TrainConfig, as_dict
    from spodify.entry import register_configs

    register_configs()
    check_config_targets(as_dict(TrainConfig()), "TrainConfig")
    conf = Path(__file__).resolve().parents[1] / "conf"
    with initialize_config_dir(str(conf), version_base=None):
        for model in ("mlp", "mlp_small"):
            cfg = compose("train", overrides=[f"model={model}"])
            check_config_targets({k: cfg[k] for k in ("model", "optim", "guide")}, f"conf model={model}")
