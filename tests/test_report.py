"""report.html (spodify.viz.report, written by evaluate.py): the page's content, and the page in a
real headless browser (Debian's chromium): it loads without a console message, every image
renders, and the table holds the numbers of metrics.json.

The browser check loads the report in an iframe of a test-only wrapper page (in tmp_path) whose
script reads the report's DOM and writes what it found into its own DOM for `--dump-dom`; the
report itself has no script. Under CI (CI=true) a missing browser fails; elsewhere it skips.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from spodify.viz.report import report_html

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]

WRAPPER = """<!DOCTYPE html><html><head><meta charset="utf-8"></head><body>
<iframe id="report" src="REPORT" style="width:1200px;height:2000px"></iframe><pre id="found">pending</pre>
<script>
document.getElementById("report").addEventListener("load", function () {
  var out = document.getElementById("found");
  try {
    var d = this.contentDocument, w = this.contentWindow;
    out.textContent = JSON.stringify({
      title: d.title,
      images: Array.from(d.images).map(function (i) { return {alt: i.alt, complete: i.complete, width: i.naturalWidth, height: i.naturalHeight}; }),
      rows: Array.from(d.querySelectorAll("table")[0].querySelectorAll("tbody tr")).map(function (tr) {
        var r = {}; Array.from(tr.cells).forEach(function (td) { r[td.dataset.key] = td.textContent; }); return r; }),
      resources: w.performance.getEntriesByType("resource").map(function (e) { return e.name; }),
      scripts: d.scripts.length
    });
  } catch (e) { out.textContent = "ERROR " + e; }
});
</script></body></html>"""


def find_chromium() -> str | None:
    """$CHROMIUM, else chromium on PATH, else /usr/bin/chromium (Debian's package); None if none runs."""
    for cand in (os.environ.get("CHROMIUM"), shutil.which("chromium"), "/usr/bin/chromium"):
        if cand and os.access(cand, os.X_OK):
            return cand
    return None


def chromium() -> str:
    """The browser's path, or a skip (a failure under CI=true) that says why there is none."""
    path = find_chromium()
    if path:
        return path
    why = "no chromium on PATH (Debian: apt-get install chromium; .ci/run installs it)"
    if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
        pytest.fail(f"{why}: under CI the report's browser test must run")
    pytest.skip(why)


def open_in_chromium(report: Path, tmp_path: Path) -> tuple[dict, list[str]]:
    """Load `report` in headless chromium through the wrapper page: (what the wrapper found, the
    browser's console lines about the report)."""
    browser = chromium()
    wrapper = tmp_path / "wrapper.html"
    wrapper.write_text(WRAPPER.replace("REPORT", report.resolve().as_uri()))
    p = subprocess.run([browser, *CHROMIUM_FLAGS, f"--user-data-dir={tmp_path / 'profile'}", "--allow-file-access-from-files",
                        "--enable-logging=stderr", "--v=0", "--virtual-time-budget=10000", "--dump-dom", wrapper.as_uri()],
                       capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, p.stderr[-3000:]
    m = re.search(r'<pre id="found">(.*?)</pre>', p.stdout, re.S)
    assert m, p.stdout[-2000:]
    text = m.group(1).replace("&quot;", '"').replace("&lt;", "<").replace("&gt;", ">").replace("&amp;", "&")
    assert not text.startswith(("pending", "ERROR")), text
    console = [line for line in p.stderr.splitlines() if "CONSOLE" in line and report.name in line]
    return json.loads(text), console


def screenshot(report: Path, png: Path, tmp_path: Path, size: str = "1200,2000") -> Path:
    """A headless screenshot of `report` (chromium --screenshot)."""
    p = subprocess.run([chromium(), *CHROMIUM_FLAGS, f"--user-data-dir={tmp_path / 'profile_shot'}", "--hide-scrollbars",
                        f"--window-size={size}", f"--screenshot={png}", report.resolve().as_uri()],
                       capture_output=True, text=True, timeout=180)
    assert p.returncode == 0 and png.is_file(), p.stderr[-3000:]
    return png


def check_report_in_browser(report: Path, metrics_json: Path, tmp_path: Path, min_images: int) -> dict:
    """The browser checks every report gets: no console message, every image decoded, nothing
    fetched, no script, and every cell of the metrics table equal to metrics.json (as printed)."""
    found, console = open_in_chromium(report, tmp_path)
    assert console == [], console  # the report has no script: any console line is a load error or a blocked request
    assert found["scripts"] == 0 and found["resources"] == []  # nothing loaded beyond the page's own data: URIs
    assert len(found["images"]) >= min_images
    for img in found["images"]:
        assert img["complete"] and img["width"] > 0 and img["height"] > 0, img
    metrics = json.loads(metrics_json.read_text())
    rows = {str(r.get("generator", "")): r for r in [metrics, *(metrics.get("baselines") or {}).values()]}
    assert sorted(cells["generator"] for cells in found["rows"]) == sorted(rows)  # one row each: model, oracle, gaussian
    checked = 0
    for cells in found["rows"]:
        row = rows[cells["generator"]]
        for key, text in cells.items():
            value = row.get(key)
            if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
                assert math.isclose(float(text), value, rel_tol=5e-4, abs_tol=1e-12), (key, text, value)
                checked += 1
    assert checked >= 4 * len(rows)  # at least MMD, COV, 1-NNA, JSD of every row
    return found


# --------------------------------------------------------------------- the page itself (no browser)

def test_a_missing_browser_skips_outside_ci_and_fails_under_ci(monkeypatch):
    monkeypatch.setattr(f"{__name__}.find_chromium", lambda: None)
    monkeypatch.delenv("CI", raising=False)
    with pytest.raises(pytest.skip.Exception, match="no chromium"):
        chromium()
    monkeypatch.setenv("CI", "true")
    with pytest.raises(pytest.fail.Exception, match="under CI the report's browser test must run"):
        chromium()


def _png(path: Path) -> Path:
    from spodify.viz.figures import new_figure, save_png

    fig = new_figure((2, 2))
    fig.add_subplot().plot([0, 1], [0, 1])
    return save_png(fig, path)


def test_report_escapes_values_embeds_images_and_has_no_script(tmp_path):
    metrics = {"generator": "model", "mmd_cd": 1.23456, "cov_cd": 40.0, "nna_cd": 61.5, "jsd": 0.05, "run_dir": "<script>x</script>",
               "baselines": {"oracle": {"generator": "oracle", "mmd_cd": 1.0, "cov_cd": 50.0, "nna_cd": 50.0, "jsd": 0.01}}}
    page = report_html(metrics, {"model: sample gallery": _png(tmp_path / "g.png"), "oracle: gallery": tmp_path / "missing.png"},
                       ["mmd_cd", "cov_cd", "nna_cd", "jsd"], {"mmd_cd": "MMD & co"}, {"model.width": "<b>"})
    assert "<script" not in page and "&lt;script&gt;x&lt;/script&gt;" in page and "&lt;b&gt;" in page and "MMD &amp; co" in page
    assert page.count('src="data:image/png;base64,') == 1 and "oracle: gallery: no picture" in page
    assert not re.search(r"(src|href)=\"(?!data:)", page) and "http://" not in page and "https://" not in page
    assert ">1.235<" in page and ">oracle<" in page


def test_report_shows_optional_keys_only_when_present():
    base = {"generator": "model", "mmd_cd": 1.0}
    plain = report_html(base, {}, ["mmd_cd"])
    assert "Timings" not in plain and "stage" not in plain and 'class="verdict"' not in plain
    assert "novelty against" not in plain and "split" not in plain
    page = report_html({**base, "split": "test", "novelty_verdict": "The samples are new shapes.", "seconds": 12.5, "novelty_train_rows": 900,
                        "stage_seconds": {"prepare": 3.25, "train": 100.0}}, {}, ["mmd_cd"])
    assert "split test" in page and "The samples are new shapes." in page and "novelty against 900 training shapes" in page
    assert "stage prepare (s)" in page and ">3.25<" in page and "evaluation of these samples (s)" in page and ">12.5<" in page


# --------------------------------------------------------------------- a real evaluation, in a real browser

@pytest.fixture(scope="module")
def folder_eval(tmp_path_factory):
    """evaluate.py samples= references= train=: 6 solids against 4, novelty on 6 (a real evaluation)."""
    from spodify.config import EvaluateConfig
    from spodify.pipeline.evaluate import evaluate_folders
    from tests.test_entry_points import solid

    base = tmp_path_factory.mktemp("report")
    for name, ids in (("samples", range(6)), ("refs", range(10, 14)), ("train", range(20, 26))):
        (base / name).mkdir()
        for i in ids:
            solid(i).export(base / name / f"{name}_{i:02d}.obj")
    cfg = EvaluateConfig(samples=str(base / "samples"), references=str(base / "refs"), train=str(base / "train"), out_dir=str(base / "eval"),
                         n_points=256, device="cpu", progress=False, cache_dir=str(base / "cache"), chamfer_threads=1)
    evaluate_folders(cfg)
    return base / "eval"


def test_evaluate_folders_writes_a_report(folder_eval):
    page = (folder_eval / "report.html").read_text()
    metrics = json.loads((folder_eval / "metrics.json").read_text())
    assert "<script" not in page and "Content-Security-Policy" in page
    assert page.count('src="data:image/png;base64,') == 3  # the samples' gallery, the novelty histogram, the pairs
    assert f">{metrics['nna_cd']:.4g}<" in page


def test_report_in_headless_chromium(folder_eval, tmp_path):
    found = check_report_in_browser(folder_eval / "report.html", folder_eval / "metrics.json", tmp_path, min_images=3)
    assert found["title"] == "SpoDify evaluation"
    png = screenshot(folder_eval / "report.html", tmp_path / "shot.png", tmp_path)
    from PIL import Image

    img = np.asarray(Image.open(png).convert("L"))
    assert img.shape == (2000, 1200) and img.std() > 5  # a page with content, not a blank or an error page
