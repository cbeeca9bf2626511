"""train.py, generate.py and evaluate.py as a user runs them (Hydra command lines), on tiny data.

One folder of 10 simple solids (boxes, cylinders, capsules, spheres: shapes that R = 16
resolves) plus two bad files feeds every command:
mode=reconstruct builds the artifact (and is rerun on the same cache), a two-run
sweep trains on it, evaluate.py scores a run, two folders and the sweep. Assertions
are on what the commands write: meshes, JSON keys and values, table rows.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from tests.test_report import check_report_in_browser

pytestmark = pytest.mark.slow  # ten interpreter starts, most importing torch and Lightning

ROOT = Path(__file__).resolve().parents[1]
N_GOOD = 10
ENC = ["encoder.resolution=16", "encoder.workers=0", "encoder.pictures=false"]


def run(script: str, *args: str, ok: bool = True, timeout: int = 300) -> subprocess.CompletedProcess:
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT / "src") + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.run([sys.executable, script, *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout, env=env)
    if ok:
        assert p.returncode == 0, f"{script} {' '.join(args)} failed:\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}"
    return p


def solid(i: int) -> trimesh.Trimesh:
    """The i-th test solid: four kinds, sizes varying with i."""
    s = 1.0 + 0.15 * i
    kind = i % 4
    if kind == 0:
        return trimesh.creation.box(extents=(0.6 * s, 0.4, 0.3 + 0.05 * i))
    if kind == 1:
        return trimesh.creation.cylinder(radius=0.25, height=0.4 * s, sections=24)
    if kind == 2:
        return trimesh.creation.capsule(height=0.3 * s, radius=0.2, count=[12, 12])
    return trimesh.creation.icosphere(subdivisions=2, radius=0.3).apply_scale((1.0, 0.7 * s, 0.8))


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    base = tmp_path_factory.mktemp("entry")
    meshes = base / "meshes"
    meshes.mkdir()
    for i in range(N_GOOD):
        solid(i).export(meshes / f"solid_{i:02d}.obj")
    (meshes / "sheet.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 4 3\n")  # no inside
    (meshes / "garbage.stl").write_bytes(b"\x00\x01 not an stl \xff" * 3)
    data = ["data=folder", f"data.root={meshes}", "data.validation_fraction=0.1", "data.test_fraction=0.2", f"paths.cache_dir={base / 'cache'}"]
    return {"base": base, "meshes": meshes, "data": data}


def test_reconstruct_builds_reports_and_writes_matching_meshes(world):
    base, out = world["base"], world["base"] / "rec"
    first = run("generate.py", "mode=reconstruct", "d=7", "max_shapes=1", "n_points=5000", f"out_dir={out}", *world["data"], *ENC,
                f"hydra.run.dir={base / 'log_rec'}")
    for bad in ("sheet.obj", "garbage.stl"):
        assert bad in first.stdout, first.stdout  # named on the run that built the artifact
    assert f"{N_GOOD} of {N_GOOD + 2} shapes encoded, 2 left out" in first.stdout
    res = json.loads((out / "reconstruction.json").read_text())
    assert {"artifact", "d", "rank", "resolution", "summary", "shapes", "chamfer_definition"} <= set(res)
    assert res["n_points"] == 5000 and res["d"] == 7 and res["resolution"] == 16 and res["rank"] == N_GOOD - 3  # 10 good: 1 validation + 2 test held out
    assert set(res["summary"]) == {"fit", "validation", "test"}  # nothing projected: data.select=all
    assert res["summary"]["fit"]["count"] == res["summary"]["validation"]["count"] == res["summary"]["test"]["count"] == 1
    rows = {r["split"]: r for r in res["shapes"]}
    rows["heldout"] = rows.pop("test")
    # a basis shape at full rank is its own R = 16 encoding: within a voxel (1/16)² of the source
    assert rows["fit"]["iou"] > 0.8 and 0 < rows["fit"]["chamfer"] < (1 / 16) ** 2, rows["fit"]
    assert rows["heldout"]["iou"] > 0.3 and 0 < rows["heldout"]["chamfer"] < 0.05, rows["heldout"]
    for row in rows.values():
        mesh = trimesh.load(row["file"], force="mesh")
        assert len(mesh.faces) > 0 and np.all(np.abs(mesh.vertices) <= 0.5 + 1e-6)
        assert Path(row["file"]).name == f"{row['id']}.obj"
    # its printed summary says the same
    assert "[reconstruct] fit: 1/1 shapes" in first.stdout and "[reconstruct] test: 1/1 shapes" in first.stdout
    world["artifact"] = res["artifact"]


def test_reconstruct_unseen_inputs_rerun_on_the_same_cache(world, tmp_path):
    """inputs=: meshes outside the data set (a .glb among them) in the same basis; the rerun still names
    the data set's files that were left out, although the artifact is reused."""
    inputs = tmp_path / "new"
    inputs.mkdir()
    solid(11).export(inputs / "unseen.glb")
    (inputs / "broken.obj").write_text("v 0 0 0\n")
    out = tmp_path / "rec"
    again = run("generate.py", "mode=reconstruct", "d=7", "n_points=5000", f"inputs={inputs}", f"out_dir={out}", *world["data"], *ENC,
                f"hydra.run.dir={tmp_path / 'log'}")
    for bad in ("sheet.obj", "garbage.stl"):
        assert bad in again.stdout, again.stdout
    res = json.loads((out / "reconstruction.json").read_text())
    if "artifact" in world:
        assert res["artifact"] == world["artifact"]  # reused, not rebuilt
    assert set(res["summary"]) == {"inputs"} and res["summary"]["inputs"]["count"] == 2
    rows = {r["id"]: r for r in res["shapes"]}
    assert "error" in rows["broken"] and "file" not in rows["broken"]
    assert rows["unseen"]["iou"] > 0.3 and (out / "unseen.obj").exists()


@pytest.fixture(scope="module")
def sweep(world):
    """train.py -m d=2,4: a two-run sweep on the folder's artifact (built by the reconstruct test or here)."""
    sweep = world["base"] / "multirun"
    p = run("train.py", "-m", "d=2,4", "model=mlp_small", "guide.enabled=false", "batch_size=4", "trainer.max_steps=30", "trainer.val_check_interval=15",
            "trainer.enable_progress_bar=false", "monitor.preview_every_n_steps=0", "num_threads=1", "trainer.accelerator=cpu",
            *world["data"], *ENC, f"hydra.sweep.dir={sweep}", "hydra.sweep.subdir=d${d}")
    assert "sheet.obj" in p.stdout and "garbage.stl" in p.stdout  # training reports the left-out shapes too
    return sweep


def test_train_sweep_writes_runs(sweep):
    for d in (2, 4):
        info = json.loads((sweep / f"d{d}" / "run.json").read_text())
        assert info["d"] == d and info["global_step"] == 30 and Path(info["checkpoint"]).exists()


def _cov_nna_by_hand(run_dir: Path, n_points: int, normalization: str, max_references: int) -> tuple[float, float, float, float]:
    """COV and 1-NNA (overall, references, samples; %) recomputed from the samples evaluate.py wrote and the
    run's test references: the protocol's point clouds, Chamfer by brute force in numpy, plain loops."""
    from spodify.config import EvaluateConfig
    from spodify.encoder.artifact import SpectralArtifact
    from spodify.pipeline.evaluate import _source_meshes, pointclouds

    info = json.loads((run_dir / "run.json").read_text())
    art = SpectralArtifact.load(info["artifact_dir"])
    refs = _source_meshes(art.meta, art.split_ids("test")[:max_references], "references")
    files = json.loads((run_dir / "samples" / "generation.json").read_text())["meshes"][:len(refs)]  # n = references
    samples = [trimesh.load(run_dir / "samples" / f, force="mesh", process=False) if f else None for f in files]
    seed = EvaluateConfig().seed
    S, _ = pointclouds(samples, n_points, seed, normalization, "samples")
    R, _ = pointclouds(refs, n_points, seed + 1_000_003, normalization, "references")

    def cd(a: np.ndarray, b: np.ndarray) -> float:
        d2 = ((a.astype(np.float64)[:, None] - b.astype(np.float64)[None]) ** 2).sum(-1)
        return float(d2.min(1).mean() + d2.min(0).mean())

    clouds = [(c, "r") for c in R] + [(c, "s") for c in S]
    D = np.array([[cd(a, b) for b, _ in clouds] for a, _ in clouds])
    covered = {int(np.argmin(D[len(R) + i, : len(R)])) for i in range(len(S))}
    right = {"r": [], "s": []}
    for i, (_, lab) in enumerate(clouds):
        j = min((k for k in range(len(clouds)) if k != i), key=lambda k: D[i, k])
        right[lab].append(clouds[j][1] == lab)
    acc = lambda xs: 100.0 * sum(xs) / len(xs)  # noqa: E731
    return 100.0 * len(covered) / len(R), acc(right["r"] + right["s"]), acc(right["r"]), acc(right["s"])


def test_evaluate_run_dir_max_references_unit_sphere(sweep, tmp_path):

    run_dir = sweep / "d4"
    p = run("evaluate.py", f"run_dir={run_dir}", "n_points=256", "device=cpu", "max_references=2", "novelty_train=4",
            "normalization=unit_sphere", f"hydra.run.dir={run_dir / 'log_eval'}")
    assert "sheet.obj" in p.stdout and "garbage.stl" in p.stdout  # a run's artifact names what it left out
    m = json.loads((run_dir / "eval" / "metrics.json").read_text())
    assert m["num_references"] == 2 and m["num_samples"] == 2 and m["d"] == 4
    assert m["protocol"]["normalization"] == "unit_sphere" and m["protocol"]["n_points"] == 256
    cov, nna, nna_ref, nna_sample = _cov_nna_by_hand(run_dir, n_points=256, normalization="unit_sphere", max_references=2)
    assert m["cov_cd"] == cov and m["nna_cd"] == nna  # recomputed here from the written meshes
    assert (m["nna_cd_acc_ref"], m["nna_cd_acc_sample"]) == (nna_ref, nna_sample)
    assert m["mmd_cd"] > 0 and np.isfinite(m["novelty_median"])
    eff = (run_dir / "eval" / "efficiency.md").read_text().splitlines()
    assert len(eff) == 3 and "representation_dim" in eff[0] and eff[2].startswith("| 4 |")
    assert json.loads((run_dir / "samples" / "generation.json").read_text())["num_samples"] == 2
    # report.html: the model's gallery beside the oracle's and the Gaussian's, in a real browser
    assert all((run_dir / "eval" / "baselines" / k / "gallery.png").is_file() for k in ("oracle", "gaussian"))
    page = (run_dir / "eval" / "report.html").read_text()
    assert "d4" in page and "model.width" in page and "training wall time (s)" in page
    check_report_in_browser(run_dir / "eval" / "report.html", run_dir / "eval" / "metrics.json", tmp_path, min_images=5)


def test_evaluate_sweep_regenerate(sweep, tmp_path):
    """sweep_dir=: one row per run, d ascending; regenerate=true samples and scores every run again."""
    gen = sweep / "d4" / "samples" / "generation.json"
    stamp = gen.stat().st_mtime_ns if gen.exists() else None
    run("evaluate.py", f"sweep_dir={sweep}", "n_points=256", "device=cpu", "max_references=2", "novelty_train=0",
        "regenerate=true", f"hydra.run.dir={tmp_path / 'log_sw'}")
    lines = (sweep / "sweep_metrics.csv").read_text().splitlines()
    header = lines[0].split(",")
    assert header[0] == "d" and "mmd_cd" in header and len(lines) == 3
    assert [line.split(",")[0] for line in lines[1:]] == ["2", "4"]
    rows = json.loads((sweep / "sweep_metrics.json").read_text())
    assert [r["num_references"] for r in rows] == [2, 2] and [str(r["d"]) for r in rows] == ["2", "4"]
    assert all("novelty_median" not in r for r in rows)  # novelty_train=0 reached every run
    assert stamp is None or gen.stat().st_mtime_ns != stamp  # sampled again
    md = (sweep / "sweep_metrics.md").read_text().splitlines()
    assert len(md) == 4 and md[2].startswith("| 2 |") and md[3].startswith("| 4 |")


def test_evaluate_two_folders(sweep, world, tmp_path):
    refs = tmp_path / "refs"
    refs.mkdir()
    for i in range(3):
        solid(20 + i).export(refs / f"ref_{i}.obj")
    samples = sweep / "d2" / "samples"  # written by the sweep's evaluation
    run("evaluate.py", f"samples={samples}", f"references={refs}", f"train={world['meshes']}", "n_points=256", "device=cpu",
        f"out_dir={tmp_path / 'ev'}", f"hydra.run.dir={tmp_path / 'log_ev'}")
    m = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    assert m["num_references"] == 3 and m["references"] == str(refs) and m["samples"] == str(samples)
    assert np.isfinite(m["novelty_median"]) and m["mmd_cd"] > 0
    csv_lines = (tmp_path / "ev" / "metrics.csv").read_text().splitlines()
    assert csv_lines[0].startswith("mmd_cd,cov_cd,nna_cd,jsd") and len(csv_lines) == 2


@pytest.mark.parametrize(
    "script, override, named",
    [
        ("train.py", "encoder.limiter=tanhh", "encoder.limiter='tanhh' is not one of: tanh, clip, none"),
        ("generate.py", "mode=reconstruct d=0", "d=0 is outside the allowed range [1, inf]"),
        ("evaluate.py", "normalization=unit_ball samples=a references=b", "normalization='unit_ball' is not one of: unit_cube, unit_sphere"),
        ("train.py", "+experiment=paper_data", "+experiment=paper_data: 'experiment' is in train.yaml's defaults list, so drop the '+'"),
        ("train.py", "trainer.max_step=5", "Key 'max_step' not in 'TrainerConfig'"),
        ("evaluate.py", "emd=true emd_method=hungarian samples=a references=b", "emd_method='hungarian' is not one of: auction, exact, sinkhorn"),
    ],
)
def test_bad_settings_fail_at_start_naming_the_key(world, tmp_path, script, override, named):
    cache = tmp_path / "cache"
    extra = [f"paths.cache_dir={cache}"] if script != "evaluate.py" else []
    p = run(script, *override.split(), *extra, f"hydra.run.dir={tmp_path / 'log'}", ok=False, timeout=120)
    assert p.returncode != 0
    assert named in p.stderr, p.stderr[-2000:]
    assert not cache.exists()  # nothing was encoded or written
