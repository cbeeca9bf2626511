"""evaluate.py's report.html: one self-contained page to open from disk.

`report_html` is a pure function from the numbers evaluate.py wrote (metrics.json's dict, its
baseline rows) and the PNG paths to an HTML string: the metrics table with the baseline rows,
the sample gallery beside the Gaussian's and the oracle's, the novelty pictures, the run's
settings and timings. Images are embedded as base64 `data:` URIs and the CSS is inline; the
page has no script and loads nothing over the network (its Content-Security-Policy, `CSP`,
forbids both in any browser). Every value is escaped (html.escape).

Optional metrics.json keys are shown when present and skipped when absent: split,
novelty_train_rows, novelty_verdict (a sentence), stage_seconds (stage → seconds).
"""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Optional

__all__ = ["report_html", "image_data_uri", "TIMING_KEYS", "CSP"]

#: the page's Content-Security-Policy: no script, no network; only inline CSS and data: images
CSP = "default-src 'none'; img-src data:; style-src 'unsafe-inline'"

#: the efficiency row's keys (evaluate.efficiency_row) and evaluation seconds, in the order shown
TIMING_KEYS = {
    "train_duration_s": "training wall time (s)",
    "it_per_s": "training it/s",
    "train_peak_memory_mb": "training peak memory (MB)",
    "inference_s_per_object": "inference s / object",
    "sampling_s_per_object": "sampling s / object",
    "decoding_s_per_object": "decoding s / object",
    "seconds": "evaluation of these samples (s)",
    "representation_dim": "representation d",
    "compression_rate": "compression d / R³",
}

_CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:2em auto;max-width:1200px;padding:0 1em;color:#222}
h1{font-size:1.5em;margin-bottom:.2em}h2{font-size:1.15em;margin-top:1.6em;border-bottom:1px solid #ddd;padding-bottom:.2em}
p.sub{color:#666;margin-top:0}p.verdict{background:#f3f6fa;border-left:4px solid #2b7bd9;padding:.5em .8em}
table{border-collapse:collapse;font-size:.9em}th,td{border:1px solid #ccc;padding:.3em .6em;text-align:right}
th{background:#f3f3f3}td:first-child,th:first-child{text-align:left}tr.model td{font-weight:600}
.row{display:flex;flex-wrap:wrap;gap:1em}figure{margin:0;flex:1 1 360px}
figure img{max-width:100%;max-height:640px;width:auto;height:auto;border:1px solid #ddd}figcaption{font-size:.9em;color:#444;margin-top:.2em}
table.kv td{text-align:left}pre{background:#f7f7f7;padding:.8em;overflow:auto;font-size:.8em}p.missing{color:#999;font-style:italic}
"""


def image_data_uri(path: str | Path) -> str:
    """A PNG file as a `data:image/png;base64,…` URI."""
    return "data:image/png;base64," + base64.b64encode(Path(path).read_bytes()).decode("ascii")


def _esc(v: Any) -> str:
    return html.escape(str(v), quote=True)


def _fmt(v: Any) -> str:
    """A table cell's text: floats to 4 significant digits (as metrics.md), None empty."""
    if v is None:
        return ""
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else (f"{v:.4g}" if abs(v) < 1000 else f"{v:.0f}")
    return str(v)


def _table(rows: Sequence[Mapping[str, Any]], columns: Sequence[str], headers: Mapping[str, str], row_class: Sequence[str] = ()) -> str:
    head = "".join(f"<th>{_esc(headers.get(c, c))}</th>" for c in columns)
    body = []
    for i, r in enumerate(rows):
        cls = f' class="{_esc(row_class[i])}"' if i < len(row_class) and row_class[i] else ""
        cells = "".join(f'<td data-key="{_esc(c)}">{_esc(_fmt(r.get(c)))}</td>' for c in columns)
        body.append(f"<tr{cls}>{cells}</tr>")
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def _pairs(items: Mapping[str, Any]) -> str:
    """A two-column key | value table."""
    rows = "".join(f'<tr><td>{_esc(k)}</td><td data-key="{_esc(k)}">{_esc(_fmt(v))}</td></tr>' for k, v in items.items())
    return f'<table class="kv"><tbody>{rows}</tbody></table>'


def _figure(caption: str, path: Optional[str | Path]) -> str:
    if path is None or not Path(path).is_file():
        return f'<figure><p class="missing">{_esc(caption)}: no picture</p></figure>'
    return (f'<figure><img src="{image_data_uri(path)}" alt="{_esc(caption)}">'
            f"<figcaption>{_esc(caption)}</figcaption></figure>")


def report_html(
    metrics: Mapping[str, Any],
    images: Mapping[str, Optional[str | Path]],
    columns: Sequence[str],
    headers: Mapping[str, str] | None = None,
    settings: Mapping[str, Any] | None = None,
    config_text: Optional[str] = None,
    title: str = "SpoDify evaluation",
) -> str:
    """The report page as one HTML string.

    metrics: metrics.json's dict (the model's row; `metrics["baselines"]` the oracle and Gaussian
      rows, each with "generator"); images: caption → PNG path (None or a missing file: a note
      instead), in order, those whose caption names a "gallery" side by side under Galleries, the
      others under Novelty; columns / headers: the table's metric
      keys and their titles (evaluate.HEADERS); settings: key settings (dotted key → value);
      config_text: the run's composed config (YAML), shown folded.
    """
    headers = dict(headers or {})
    baselines = metrics.get("baselines") or {}
    rows = [metrics, *baselines.values()] if isinstance(baselines, Mapping) else [metrics]
    cols = ["generator", *[c for c in columns if c != "generator"]]
    classes = ["model", *["baseline"] * (len(rows) - 1)]
    subtitle = " · ".join(_esc(f"{k} {metrics[k]}") for k in ("run_dir", "samples", "split") if metrics.get(k) is not None)
    counts = [f"{metrics[k]} {k.split('_')[1]}" for k in ("num_samples", "num_references") if metrics.get(k) is not None]
    if metrics.get("novelty_train_rows") is not None:
        counts.append(f"novelty against {metrics['novelty_train_rows']} training shapes")
    n = " · ".join(_esc(c) for c in counts)
    parts = [f"<h1>{_esc(title)}</h1>", f'<p class="sub">{subtitle}{" · " if subtitle and n else ""}{n}</p>']
    if metrics.get("novelty_verdict"):
        parts.append(f'<p class="verdict">{_esc(metrics["novelty_verdict"])}</p>')
    parts += ["<h2>Metrics</h2>", _table(rows, cols, {**headers, "generator": "generator"}, classes)]
    figures = list(images.items())
    galleries = [(c, p) for c, p in figures if "gallery" in c.lower()]
    others = [(c, p) for c, p in figures if "gallery" not in c.lower()]
    if galleries:
        parts += ["<h2>Galleries</h2>", '<div class="row">' + "".join(_figure(c, p) for c, p in galleries) + "</div>"]
    if others:
        parts += ["<h2>Novelty</h2>", '<div class="row">' + "".join(_figure(c, p) for c, p in others) + "</div>"]
    timings = {TIMING_KEYS[k]: metrics[k] for k in TIMING_KEYS if metrics.get(k) is not None}
    stages = metrics.get("stage_seconds")
    if isinstance(stages, Mapping):
        timings.update({f"stage {k} (s)": v for k, v in stages.items()})
    if timings:
        parts += ["<h2>Timings</h2>", _pairs(timings)]
    if settings:
        parts += ["<h2>Settings</h2>", _pairs(settings)]
    if isinstance(metrics.get("protocol"), Mapping):
        parts += ["<h2>Protocol</h2>", _pairs(dict(metrics["protocol"]))]
    if config_text:
        parts.append(f"<details><summary>The run's composed config</summary><pre>{_esc(config_text)}</pre></details>")
    body = "\n".join(parts)
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f'<meta http-equiv="Content-Security-Policy" content="{_esc(CSP)}"><title>{_esc(title)}</title>'
            f"<style>{_CSS}</style></head>\n<body>\n{body}\n</body></html>\n")
