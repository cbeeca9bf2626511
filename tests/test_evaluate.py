"""evaluate.py's layers: two mesh folders, a sweep table, the efficiency columns."""

import json
from pathlib import Path

import pytest
import yaml

from spodify.config import EvaluateConfig
from spodify.data.procedural import generate_shape
from spodify.pipeline.evaluate import evaluate, evaluate_sweep, run_overrides


def _folder(root: Path, family: str, start: int, n: int) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    for i in range(start, start + n):
        generate_shape(family, i, 0).export(root / f"{family}_{i}.obj")
    return root


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    t = tmp_path_factory.mktemp("sets")
    return {
        "chairs_a": _folder(t / "chairs_a", "chairs", 0, 8),
        "chairs_b": _folder(t / "chairs_b", "chairs", 100, 8),
        "planes": _folder(t / "planes", "airplanes", 0, 8),
    }


def _cfg(**kw):
    return EvaluateConfig(n_points=512, progress=False, device="cpu", **kw)


def test_two_folders_same_family_vs_other_family(folders, tmp_path):
    same = evaluate(_cfg(samples=str(folders["chairs_a"]), references=str(folders["chairs_b"]), train=str(folders["chairs_b"]), out_dir=str(tmp_path / "same")))
    other = evaluate(_cfg(samples=str(folders["planes"]), references=str(folders["chairs_b"]), out_dir=str(tmp_path / "other")))
    assert other["nna_cd"] == pytest.approx(100.0)  # airplanes vs chairs: perfectly separable
    assert same["nna_cd"] < other["nna_cd"] and same["mmd_cd"] < other["mmd_cd"] and same["jsd"] < other["jsd"]
    assert same["single_component"] == 100.0 and same["watertight"] == 100.0
    for name in ("metrics.json", "metrics.csv", "metrics.md", "novelty.png", "novelty.json"):
        assert (tmp_path / "same" / name).exists(), name
    assert "MMD-CD" in (tmp_path / "same" / "metrics.md").read_text()
    self_set = evaluate(_cfg(samples=str(folders["chairs_a"]), references=str(folders["chairs_a"]), out_dir=str(tmp_path / "self")))
    assert self_set["cov_cd"] == pytest.approx(100.0) and self_set["mmd_cd"] < same["mmd_cd"]


def test_sweep_table_has_overrides_as_columns(tmp_path):
    sweep = tmp_path / "multirun"
    for i, (d, lam) in enumerate([(256, 0.0), (512, 0.3), (1000, 0.3)]):
        run = sweep / f"d={d},loss.lambda={lam}"
        (run / ".hydra").mkdir(parents=True)
        (run / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump([f"d={d}", f"loss.lambda={lam}"]))
        (run / "run.json").write_text(json.dumps({"it_per_s": 100.0 + i}))
        (run / "eval").mkdir()
        (run / "eval" / "metrics.json").write_text(json.dumps({"mmd_cd": 1.0 + i, "cov_cd": 50.0, "nna_cd": 60.0, "jsd": 0.1}))
    rows = evaluate_sweep(_cfg(sweep_dir=str(sweep)), evaluate_run=None)
    # numeric order, although "d=1000,…" sorts first by name
    assert [r["d"] for r in rows] == ["256", "512", "1000"] and [r["loss.lambda"] for r in rows] == ["0.0", "0.3", "0.3"]
    md = (sweep / "sweep_metrics.md").read_text()
    assert md.splitlines()[0].startswith("| d | loss.lambda |") and "| 512 | 0.3 | 2 |" in md
    assert (sweep / "sweep_metrics.csv").read_text().splitlines()[0].startswith("d,loss.lambda,mmd_cd")
    assert run_overrides(sweep / "d=256,loss.lambda=0.0") == {"d": "256", "loss.lambda": "0.0"}


def test_evaluate_needs_an_input():
    with pytest.raises(ValueError, match="run_dir"):
        evaluate(_cfg())
    with pytest.raises(FileNotFoundError, match="not a directory"):
        evaluate(_cfg(samples="/nonexistent", references="/nonexistent"))


def test_copies_of_training_shapes_read_as_memorising(folders, tmp_path):
    """The copy test: samples that ARE training shapes (sampled afresh) sit at the copies' novelty,
    far below new shapes'; new chairs of the same family sit at the references' novelty."""
    chairs_new = _folder(tmp_path / "chairs_new", "chairs", 200, 8)
    kw = dict(references=str(folders["chairs_b"]), train=str(folders["chairs_a"]))
    cfg = lambda **k: EvaluateConfig(n_points=2048, progress=False, device="cpu", baselines=False, **kw, **k)  # noqa: E731
    copies = evaluate(cfg(samples=str(folders["chairs_a"]), out_dir=str(tmp_path / "copies")))
    new = evaluate(cfg(samples=str(chairs_new), out_dir=str(tmp_path / "new")))
    planes = evaluate(cfg(samples=str(folders["planes"]), out_dir=str(tmp_path / "planes")))
    ref = copies["heldout_novelty_median"]
    assert new["heldout_novelty_median"] == ref  # the same references, the same training set
    # copies: within the sampling noise of 2048-point clouds, far below new shapes
    assert copies["novelty_median"] < 0.15 * ref and copies["copies_novelty_median"] < 0.15 * ref
    assert copies["novelty_verdict"]["verdict"] == "memorises"
    assert new["novelty_verdict"]["verdict"] == "does not copy" and 0.5 < new["novelty_ratio"] < 2.0
    assert planes["novelty_verdict"]["verdict"] == "farther than new shapes"
    md = (tmp_path / "copies" / "metrics.md").read_text()
    assert "Verdict: the samples sit as close to training shapes as copies do" in md
    saved = json.loads((tmp_path / "copies" / "metrics.json").read_text())
    assert saved["novelty_verdict"] == copies["novelty_verdict"] and saved["novelty_train_rows"] == 8
