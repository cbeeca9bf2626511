"""The whole pipeline on a real (encoder-built) artifact: basis-loss shortcut, train, evaluate."""

import json
import warnings

import numpy as np
import pytest
import trimesh
from omegaconf import OmegaConf

from spodify.config import DataConfig, EncoderConfig, EvaluateConfig, TrainConfig
from spodify.diffusion.loss import check_basis_shortcut
from spodify.encoder.artifact import SpectralArtifact
from spodify.pipeline.evaluate import evaluate
from spodify.pipeline.prepare import prepare_artifact
from spodify.training.run import train

warnings.filterwarnings("ignore", message=".*(LeafSpec|smaller than the logging interval|weights_only).*")


@pytest.fixture(scope="module")
def real(tmp_path_factory):
    base = tmp_path_factory.mktemp("pipeline")
    data = DataConfig(name="chairs", family="chairs", num_shapes=30, validation_fraction=0.2, test_fraction=0.2)
    enc = EncoderConfig(resolution=24, workers=2, pictures=False)
    return SpectralArtifact.load(prepare_artifact(data, enc, base / "cache", progress=False)), base


def _chamfer(a: np.ndarray, b: np.ndarray) -> float:
    from scipy.spatial import cKDTree

    da, _ = cKDTree(b).query(a)
    db, _ = cKDTree(a).query(b)
    return float(np.mean(da**2) + np.mean(db**2))


def _metrics_by_hand(run_dir, art, n_points: int, seed: int = 0) -> dict:
    """MMD ×10³, COV %, 1-NNA % of a run's samples against the artifact's test source shapes."""
    import trimesh

    from spodify.config import DataConfig
    from spodify.data.sources import list_sources
    from spodify.pipeline.evaluate import pointclouds

    gen = json.loads((run_dir / "samples" / "generation.json").read_text())
    files = gen["meshes"][: len(art.split_ids("test"))]
    samples = [trimesh.load(run_dir / "samples" / f, force="mesh", process=False) if f else None for f in files]
    data = DataConfig(**{k: v for k, v in art.meta["data"].items() if k in DataConfig.__dataclass_fields__})
    by_id = {s.id: s for s in list_sources(data)}
    refs = [by_id[i].load() for i in art.split_ids("test")]  # in neither the basis nor training
    S, _ = pointclouds(samples, n_points, seed, "unit_cube", "s")
    R, _ = pointclouds(refs, n_points, seed + 1_000_003, "unit_cube", "r")
    S, R = S.astype(np.float64), R.astype(np.float64)
    D_sr = np.array([[_chamfer(s, r) for r in R] for s in S])
    D_ss = np.array([[_chamfer(a, b) if i != j else np.inf for j, b in enumerate(S)] for i, a in enumerate(S)])
    D_rr = np.array([[_chamfer(a, b) if i != j else np.inf for j, b in enumerate(R)] for i, a in enumerate(R)])
    correct = 0
    for i in range(len(S)):  # a sample is right when its nearest other cloud is a sample
        correct += D_ss[i].min() < D_sr[i].min()
    for j in range(len(R)):
        correct += D_rr[j].min() < D_sr[:, j].min()
    return {"mmd_cd": 1e3 * D_sr.min(axis=0).mean(), "cov_cd": 100.0 * len(set(D_sr.argmin(axis=1))) / len(R),
            "nna_cd": 100.0 * correct / (len(S) + len(R))}


def test_basis_loss_shortcut_on_real_artifact(real):
    art, _ = real
    for d in (8, art.rank):
        closed, materialized = check_basis_shortcut(art.features[:, :d], art.basis(d), batch_size=32)
        assert closed == pytest.approx(materialized, rel=1e-5)
        assert closed > 0


@pytest.mark.slow
def test_train_then_evaluate_a_run(real, monkeypatch):
    art, base = real
    cfg = OmegaConf.structured(TrainConfig)
    cfg.artifact_dir, cfg.d, cfg.batch_size = str(art.root), 8, 8
    cfg.model = OmegaConf.merge(cfg.model, {"width": 64, "depth": 2, "emb_dim": 32})
    cfg.guide.enabled = False
    cfg.monitor.preview_every_n_steps = 0
    cfg.trainer.merge_with({"max_steps": 40, "val_check_interval": 20, "accelerator": "cpu", "enable_progress_bar": False})
    run_dir = base / "run"
    train(cfg, run_dir=run_dir)
    result = evaluate(EvaluateConfig(run_dir=str(run_dir), n_points=256, progress=False, device="cpu"))
    assert result["num_references"] == len(art.split_ids("test")) == 6 and result["split"] == "test"
    assert result["novelty_train_rows"] == len(art.ids) == 18  # every training row (train_rows=all: fit, nothing projected here)
    assert result["novelty_verdict"]["verdict"] in ("memorises", "partly copies", "does not copy", "farther than new shapes")
    assert result["novelty_verdict"]["sentence"] in (run_dir / "eval" / "metrics.md").read_text()
    assert result["num_samples"] == 6
    # the metrics against the test shapes, recomputed another way (brute-force Chamfer, the formulas by hand)
    ref = _metrics_by_hand(run_dir, art, n_points=256)
    assert result["mmd_cd"] == pytest.approx(ref["mmd_cd"], rel=1e-4)
    assert result["cov_cd"] == pytest.approx(ref["cov_cd"]) and result["nna_cd"] == pytest.approx(ref["nna_cd"])
    assert np.isfinite(result["mmd_cd"]) and result["representation_dim"] == 8
    assert result["it_per_s"] > 0 and result["compression_rate"] == pytest.approx(8 / 24**3)
    assert result["train_peak_memory_mb"] > 0 and result["inference_s_per_object"] > 0
    for name in ("metrics.json", "metrics.md", "efficiency.md", "novelty.png"):
        assert (run_dir / "eval" / name).exists(), name
    assert json.loads((run_dir / "samples" / "generation.json").read_text())["num_samples"] == 6
    # novelty_train=0: the same metrics without the novelty search (sweeps skip their largest Chamfer matrix)
    lean = evaluate(EvaluateConfig(run_dir=str(run_dir), n_points=256, progress=False, device="cpu",
                                   novelty_train=0, out_dir=str(base / "eval_lean")))
    assert "novelty_median" not in lean and not (base / "eval_lean" / "novelty.png").exists()
    assert lean["mmd_cd"] == pytest.approx(result["mmd_cd"]) and lean["cov_cd"] == result["cov_cd"]
    # the floor and the ceiling beside the run, on the same references, in the same table
    assert set(result["baselines"]) == {"oracle", "gaussian"}
    for name, row in result["baselines"].items():
        assert row["num_samples"] == 6 and row["num_references"] == 6 and row["generator"] == name
        assert (run_dir / "eval" / "baselines" / name / "metrics.json").exists()
    table = [line for line in (run_dir / "eval" / "metrics.md").read_text().splitlines() if line.startswith("|")]
    assert [line.split("|")[1].strip() for line in table[2:]] == ["model", "oracle", "gaussian"]
    # held-out shapes' own distance to the training set, beside the samples'
    assert result["heldout_novelty_median"] > 0 and result["novelty_ratio"] == pytest.approx(
        result["novelty_median"] / result["heldout_novelty_median"])
    nov = json.loads((run_dir / "eval" / "novelty.json").read_text())
    assert len(nov["heldout_distances"]) == 6
    # a second run on the same artifact, d and references (a λ sweep) reuses the baselines' scores
    import spodify.baselines

    def no_recompute(*a, **k):
        raise AssertionError("baselines scored twice for the same artifact, d and references")

    monkeypatch.setattr(spodify.baselines, "baseline_alpha", no_recompute)
    again = evaluate(EvaluateConfig(run_dir=str(run_dir), n_points=256, progress=False, device="cpu", out_dir=str(base / "eval_again")))
    assert again["baselines"] == result["baselines"]
    assert json.loads((base / "eval_again" / "baselines" / "oracle" / "metrics.json").read_text())["mmd_cd"] == pytest.approx(
        result["baselines"]["oracle"]["mmd_cd"])
    # and each evaluation folder still has every baseline's gallery and its own report.html
    for out in (run_dir / "eval", base / "eval_again"):
        assert all((out / "baselines" / k / "gallery.png").stat().st_size > 0 for k in ("oracle", "gaussian"))
        assert (out / "report.html").read_text().count('src="data:image/png;base64,') == 5  # 3 galleries, 2 novelty pictures
    assert (base / "eval_again" / "baselines" / "oracle" / "gallery.png").read_bytes() == (
        run_dir / "eval" / "baselines" / "oracle" / "gallery.png").read_bytes()


def test_train_rows_all_adds_the_projected_shapes_never_the_references(real):
    """data.select=random fits the basis on some shapes and projects the rest: train_rows=all
    trains on those too; validation and test stay out of training and the basis."""
    from spodify.training.datamodule import SpectralDataModule

    _, base = real
    data = DataConfig(name="chairs", family="chairs", num_shapes=30, validation_fraction=0.2, test_fraction=0.2, select="random", select_n=10)
    art = SpectralArtifact.load(prepare_artifact(data, EncoderConfig(resolution=24, workers=2, pictures=False), base / "cache", progress=False))
    assert len(art.ids) == 10 and art.num_rows("projected") == 8 and art.num_rows("validation") == art.num_rows("test") == 6
    fit = SpectralDataModule(d=8, artifact_dir=art.root, on_device=False)
    every = SpectralDataModule(d=8, artifact_dir=art.root, on_device=False, train_rows="all")
    fit.setup("fit"), every.setup("fit")
    assert fit.train_alpha.shape == (10, 8) and every.train_alpha.shape == (18, 8)
    assert fit.val_alpha.shape == every.val_alpha.shape == (6, 8)
    expected = np.concatenate([art.features[:, :8], art.rows("projected", 8)[0]])
    np.testing.assert_allclose(every.normalizer.denormalize(every.train_alpha.double().numpy()), expected, rtol=1e-5, atol=1e-6)
    trained = set(art.training_rows(8, include_projected=True)[1])
    assert trained.isdisjoint(art.split_ids("test")) and trained.isdisjoint(art.split_ids("validation"))
    assert set(art.split_ids("test")).isdisjoint(art.split_ids("validation"))
    with pytest.raises(ValueError, match="train_rows"):
        SpectralDataModule(d=8, artifact_dir=art.root, train_rows="everything")


def test_evaluate_samples_a_guided_run_at_the_asked_weight(real):
    """evaluate.py guidance=w: samples drawn at w (null: the run's guide.weight), drawn again when w changes."""
    art, base = real
    cfg = OmegaConf.structured(TrainConfig)
    cfg.artifact_dir, cfg.d, cfg.batch_size = str(art.root), 8, 8
    cfg.model = OmegaConf.merge(cfg.model, {"width": 32, "depth": 1, "emb_dim": 16})
    cfg.guide.merge_with({"enabled": True, "weight": 2.5, "model": {"width": 8, "depth": 1, "emb_dim": 8}})
    cfg.monitor.preview_every_n_steps = 0
    cfg.trainer.merge_with({"max_steps": 20, "val_check_interval": 20, "accelerator": "cpu", "enable_progress_bar": False})
    run_dir = base / "guided"
    train(cfg, run_dir=run_dir)
    kw = dict(run_dir=str(run_dir), n_points=128, progress=False, device="cpu", baselines=False, novelty_train=0)
    runs = {}
    for w in (None, 1.0):
        result = evaluate(EvaluateConfig(guidance=w, out_dir=str(base / f"guided_eval_{w}"), **kw))
        gen = json.loads((run_dir / "samples" / "generation.json").read_text())
        assert gen["guidance"] == result["guidance"] == (2.5 if w is None else w)
        runs[w] = np.load(run_dir / "samples" / "alpha.npy")
    assert not np.allclose(runs[None], runs[1.0])


def _tiny_run(art, run_dir, steps: int = 40):
    cfg = OmegaConf.structured(TrainConfig)
    cfg.artifact_dir, cfg.d, cfg.batch_size = str(art.root), 8, 8
    cfg.model = OmegaConf.merge(cfg.model, {"width": 32, "depth": 1, "emb_dim": 16})
    cfg.guide.enabled = False
    cfg.monitor.preview_every_n_steps = 0
    cfg.trainer.merge_with({"max_steps": steps, "val_check_interval": steps, "accelerator": "cpu", "enable_progress_bar": False})
    train(cfg, run_dir=run_dir)
    return run_dir


@pytest.mark.slow
def test_evaluate_reuses_samples_and_clouds_only_when_made_the_same_way(real, monkeypatch, tmp_path):
    """evaluate.py draws the run's samples again when anything in samples_key differs (here the seed)
    and reuses them otherwise; the training and reference clouds come from the content-keyed cache on
    a second evaluation (no mesh is loaded); split=validation scores the validation shapes."""
    import spodify.pipeline.evaluate as ev

    art, base = real
    run_dir = _tiny_run(art, tmp_path / "run")
    kw = dict(run_dir=str(run_dir), n_points=128, progress=False, device="cpu", baselines=False, cache_dir=str(tmp_path / "cache"))
    gen_json = run_dir / "samples" / "generation.json"
    first = evaluate(EvaluateConfig(out_dir=str(tmp_path / "e0"), **kw))
    made = json.loads(gen_json.read_text())
    assert made["samples_key"] == first["samples_key"] and made["num_samples"] == first["num_references"] == 6
    assert set(first["stage_seconds"]) >= {"load", "sampling", "point clouds", "metrics", "novelty"}
    stamp = gen_json.stat().st_mtime_ns

    def no_meshes(*a, **k):
        raise AssertionError("source meshes loaded although their clouds are cached")

    monkeypatch.setattr(ev, "_source_meshes", no_meshes)
    monkeypatch.setattr(ev, "_lazy_meshes", lambda artifact, ids: (lambda i: trimesh.creation.box()))
    again = evaluate(EvaluateConfig(out_dir=str(tmp_path / "e1"), **kw))
    assert gen_json.stat().st_mtime_ns == stamp  # the same samples
    assert again["mmd_cd"] == first["mmd_cd"] and again["novelty_median"] == first["novelty_median"]
    monkeypatch.undo()
    other = evaluate(EvaluateConfig(out_dir=str(tmp_path / "e2"), seed=5, novelty_train=0, **kw))
    assert other["samples_key"] != first["samples_key"] and json.loads(gen_json.read_text())["seed"] == 5  # drawn again
    valid = evaluate(EvaluateConfig(out_dir=str(tmp_path / "e3"), split="validation", novelty_train=0, **kw))
    assert valid["split"] == "validation" and valid["num_references"] == len(art.split_ids("validation")) == 6
    assert "References: the validation split (6 shapes" in (tmp_path / "e3" / "metrics.md").read_text()


@pytest.mark.slow
def test_novelty_of_copies_and_of_the_oracle_against_every_training_row(real, tmp_path):
    """The copy test on an artifact: each oracle sample (a training row decoded) is at most its own
    reconstruction error away from the training set — its source is among the rows novelty searches —
    and copies of training shapes sit far below the test shapes' own novelty."""
    from spodify.encoder.decode import decode_features
    from spodify.metrics import novelty
    from spodify.pipeline.evaluate import _source_meshes, pointclouds

    art, base = real
    alpha, ids = art.training_rows(art.rank, include_projected=True)
    sources = _source_meshes(art.meta, ids, "training", progress=False)
    T, _ = pointclouds(sources, 1024, 11, "unit_cube", "t")
    copies, _ = pointclouds(sources, 1024, 12, "unit_cube", "c")  # the same shapes sampled afresh
    oracle_meshes = decode_features(alpha, art, progress=False)
    oracle_pc, keep = pointclouds(oracle_meshes, 1024, 13, "unit_cube", "o")
    tests_pc, _ = pointclouds(_source_meshes(art.meta, art.split_ids("test"), "test", progress=False), 1024, 14, "unit_cube", "r")
    d_copy, d_oracle = novelty(copies, T, progress=False), novelty(oracle_pc, T, progress=False)
    d_test = novelty(tests_pc, T, progress=False)["distances"]
    from spodify.metrics import chamfer_distance

    recon = np.array([chamfer_distance(oracle_pc[k], T[i]) for k, i in enumerate(keep)])
    assert np.all(d_oracle["distances"] <= recon * (1 + 1e-5) + 1e-9)  # nearest is at most its own source
    # copies sit far below new shapes; the oracle between (at R = 24 its reconstruction error is about a
    # chair-to-chair distance, so only the order is pinned here; the default's numbers are in docs/results.md)
    assert np.median(d_copy["distances"]) < 0.5 * np.median(d_test)
    assert np.median(d_copy["distances"]) < np.median(d_oracle["distances"]) <= np.median(recon) * (1 + 1e-5)
    assert np.mean(d_copy["indices"] == np.arange(len(ids))) > 0.9  # a copy's nearest is its own source


def test_source_clouds_do_not_depend_on_the_worker_count(real, monkeypatch):
    """evaluate's clouds of source meshes, loaded in processes by chunks, equal the serial path's."""
    import spodify.pipeline.evaluate as ev

    art, _ = real
    monkeypatch.setattr(ev, "CLOUD_CHUNK", 4)  # 18 training shapes: five chunks
    ids = art.training_rows(8, include_projected=True)[1]
    serial, keep = ev.pointclouds(ev._source_meshes(art.meta, ids, "t", progress=False), 256, 7, "unit_cube", "t")
    for workers in (1, 2):
        clouds, kept = ev._source_clouds(art.meta, ids, EvaluateConfig(n_points=256, workers=workers, progress=False), 7, "t")
        assert kept == keep and np.array_equal(clouds, serial)
