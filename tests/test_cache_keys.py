"""Every cache key covers every setting that changes what it caches.

Each config field is either shown to change the key (changed alone, the key changes) or declared
irrelevant, with a reason, beside the key's code (`ARTIFACT_KEY_IGNORES`, `BASELINE_KEY_IGNORES`):
a new field in neither fails here.
"""

from __future__ import annotations

import dataclasses
import inspect
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from spodify.config import DataConfig, EncoderConfig
from spodify.encoder.encode import encoder_settings
from spodify.pipeline.prepare import ARTIFACT_KEY_IGNORES, SELECTION_KEY_DEFAULTS, artifact_dir_for


def _other(value: Any, name: str) -> Any:
    """A value of the same kind that differs from `value` (validity does not matter to a key)."""
    if isinstance(value, bool):
        return not value
    if isinstance(value, Enum):
        return next(m for m in type(value) if m != value)
    if isinstance(value, int):
        return value + 1
    if isinstance(value, float):
        return value * 0.5 + 0.01
    if isinstance(value, str):
        return "median" if value == "knn" else value + "_other"
    if isinstance(value, list):
        return value + ["other"]
    if value is None:
        return 7
    raise TypeError(f"no other value for {name}={value!r}: extend _other")


def _splits(candidates: list[str], validation: list[str], test: list[str]) -> dict[str, list[str]]:
    return {"candidates": candidates, "validation": validation, "test": test}


def _dir(data: DataConfig, enc: EncoderConfig) -> Path:
    """The artifact directory for fixed rows (two candidates, one validation, one test row)."""
    return artifact_dir_for(Path("/cache"), data, enc, encoder_settings(enc), _splits(["k1", "k2"], ["k3"], ["k4"]))


@pytest.mark.parametrize("group,schema", [("data", DataConfig), ("encoder", EncoderConfig)])
def test_every_field_changes_the_artifact_key_or_is_declared_irrelevant(group, schema):
    base_data, base_enc = DataConfig(select="cluster", select_n=2), EncoderConfig()
    base = _dir(base_data, base_enc)
    missed = []
    for f in dataclasses.fields(schema):
        key = f"{group}.{f.name}"
        if key in ARTIFACT_KEY_IGNORES:
            continue
        obj = base_data if group == "data" else base_enc
        changed = dataclasses.replace(obj, **{f.name: _other(getattr(obj, f.name), key)})
        data, enc = (changed, base_enc) if group == "data" else (base_data, changed)
        if _dir(data, enc) == base:
            missed.append(key)
    assert missed == [], f"{missed}: neither in the artifact key nor in ARTIFACT_KEY_IGNORES (spodify/pipeline/prepare.py)"


def test_select_n_max_keys_by_the_count_it_resolves_to():
    """select_n=null with a cap: the artifact is that of the number it resolves to (2 candidates here)."""
    enc = EncoderConfig()
    auto = lambda cap: _dir(DataConfig(select="random", select_n=None, select_n_max=cap), enc)  # noqa: E731
    assert auto(1) == _dir(DataConfig(select="random", select_n=1), enc) != auto(2)
    assert auto(2) == auto(4000) == _dir(DataConfig(select="random", select_n=2), enc)


def test_the_declared_irrelevant_fields_exist():
    names = {f"data.{f.name}" for f in dataclasses.fields(DataConfig)} | {f"encoder.{f.name}" for f in dataclasses.fields(EncoderConfig)}
    assert set(ARTIFACT_KEY_IGNORES) <= names, set(ARTIFACT_KEY_IGNORES) - names


def test_the_key_covers_the_rows_of_each_split():
    data, enc = DataConfig(), EncoderConfig()
    s = encoder_settings(enc)
    base = artifact_dir_for(Path("/c"), data, enc, s, _splits(["k1", "k2"], ["k3"], ["k4"]))
    assert artifact_dir_for(Path("/c"), data, enc, s, _splits(["k1"], ["k2", "k3"], ["k4"])) != base  # same rows, another split
    assert artifact_dir_for(Path("/c"), data, enc, s, _splits(["k1", "k2"], ["k4"], ["k3"])) != base  # validation ↔ test
    assert artifact_dir_for(Path("/c"), data, enc, s, _splits(["k1", "k2"], ["k3"], ["k5"])) != base


def test_selection_defaults_agree_with_spodify_selection():
    from spodify import selection

    sig = inspect.signature(selection.select_representatives).parameters
    expected = {"select_points": selection.DEFAULT_POINTS, "select_eigenpairs": selection.DEFAULT_EIGENPAIRS,
                "select_bandwidth": sig["epsilon"].default}
    assert SELECTION_KEY_DEFAULTS == expected
    assert {k: getattr(DataConfig(), k) for k in expected} == expected


def test_cluster_selection_reads_the_three_settings(monkeypatch, tmp_path):
    """cluster_fit_ids hands data.select_points / select_eigenpairs / select_bandwidth to the selection."""
    from spodify import selection
    from spodify.pipeline import prepare

    seen = {}

    class Stop(Exception):
        pass

    def fake(candidates, keys, load, n, seed, n_points, n_eigenpairs, epsilon, **kw):
        seen.update(n_points=n_points, n_eigenpairs=n_eigenpairs, epsilon=epsilon)
        raise Stop

    monkeypatch.setattr(selection, "select_representatives", fake)
    data = DataConfig(select="cluster", select_n=2, select_points=123, select_eigenpairs=5, select_bandwidth=0.25)
    store = type("S", (), {"root": tmp_path})()
    with pytest.raises(Stop):
        prepare.cluster_fit_ids(["a", "b", "c"], data, store, {"a": "ka", "b": "kb", "c": "kc"})
    assert seen == {"n_points": 123, "n_eigenpairs": 5, "epsilon": 0.25}


def test_every_evaluate_field_is_in_the_baseline_key_or_declared_irrelevant():
    from spodify.config import EvaluateConfig
    from spodify.pipeline.evaluate import BASELINE_KEY_FIELDS, BASELINE_KEY_IGNORES, baseline_key

    names = [f.name for f in dataclasses.fields(EvaluateConfig)]
    assert set(BASELINE_KEY_FIELDS).isdisjoint(BASELINE_KEY_IGNORES)
    assert sorted(set(BASELINE_KEY_FIELDS) | set(BASELINE_KEY_IGNORES)) == sorted(names)
    alpha, refs = np.arange(12.0).reshape(4, 3), [object()] * 3
    cfg = EvaluateConfig()
    base = baseline_key("gaussian", "h", alpha, 4, refs, None, cfg)
    for name in BASELINE_KEY_FIELDS:
        other = dataclasses.replace(cfg, **{name: _other(getattr(cfg, name), name)})
        assert baseline_key("gaussian", "h", alpha, 4, refs, None, other) != base, name
    changed = alpha.copy()
    changed[0, 0], changed[1, 0] = changed[1, 0], changed[0, 0]  # the same sum, other α
    assert baseline_key("gaussian", "h", changed, 4, refs, None, cfg) != base
