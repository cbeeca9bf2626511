"""The oracle's chairs at each resolution (issue 24: "the R × d × k table of the oracle … with galleries at each R").

One PNG: a grid whose columns are the same validation chairs, the first row their source meshes
(regenerated from the data source each artifact's meta.json records) and then one row per artifact:
the oracle, i.e. that chair's stored validation α (α = C V, in neither the basis nor training;
`SpectralArtifact.rows("validation")`) truncated to its first d features and decoded through that
artifact's basis (`spodify.encoder.decode.SpectralDecoder`: α V_dᵀ → inverse DWT → marching cubes),
each drawn by the project's renderer (`spodify.viz.render.render_meshes`, the galleries' 3/4 view).
Under every cell: its piece count (`spodify.metrics.mesh_components`, collapsed faces dropped), green
where the mesh is one piece. A markdown table of how many of the shown chairs each row keeps in one
piece is printed at the end.

The chairs: `--ids`, or the first `--shapes` validation chairs common to every artifact's validation
split (in the first artifact's order: its first `--shapes` validation chairs when all artifacts were
built over the same data). Every chair must be in every artifact's validation split and be the same
shape there (its source fingerprint, `ShapeSource.fingerprint`, agrees); the script stops otherwise.

The artifacts are decoded one at a time and each decoder (its V_d copy: 4.3 GB at R = 256, d = 512)
is freed before the next.

    python benchmarks/oracle_gallery.py --artifacts .cache/artifacts/chairs-R64-… .cache/artifacts/chairs-R256-… \\
        --shapes 8 --d 512 --out docs/img/oracle_by_resolution.png
"""

from __future__ import annotations

import argparse
import gc
import time
from pathlib import Path

import numpy as np


def _font(size: int):
    from PIL import ImageFont

    try:
        from matplotlib import font_manager

        return ImageFont.truetype(font_manager.findfont("DejaVu Sans"), size)
    except Exception:  # noqa: BLE001 — any font will do
        return ImageFont.load_default(size=size)


def artifact_label(art, d: int) -> str:
    """'128³ k=8 n=4000 d=512' from the artifact's meta: R, the limiter (k = tanh_scale), the fit rows n."""
    meta = art.meta
    enc = meta.get("encoder") or {}
    settings = meta.get("row_settings") or {}
    R = int(meta.get("resolution") or enc.get("resolution") or settings.get("resolution"))
    limiter = meta.get("limiter") or enc.get("limiter") or "tanh"
    if limiter == "tanh":
        lim = f"k={float(enc.get('tanh_scale', settings.get('tanh_scale', 1.0))):g}"
    else:
        lim = f"{limiter} {float(enc.get('clip_value', settings.get('clip_value', 0.0))):g}"
    n = int(meta.get("num_fit", len(art.ids)))
    return f"{R}³ {lim} n={n} d={d}"


def data_config(art):
    from spodify.config import DataConfig, config_from_record

    return config_from_record(DataConfig, art.meta.get("data"))


def shape_caption(src) -> str:
    """'four_legs/arms/slatted ×4' for a procedural chair (its variant, the slats' count), else ''."""
    if src.path is not None or not src.family:
        return ""
    from spodify.data.procedural import shape_params

    p = shape_params(src.family, src.index, src.seed)
    text = str(p.get("variant", ""))
    if p.get("back") == "slatted":
        text += f" ×{p['n_slats']}"
    return text


def choose_ids(arts, ids: list[str] | None, shapes: int) -> list[str]:
    """The chairs shown: `ids`, or the first `shapes` validation ids common to every artifact."""
    val = [art.split_ids("validation") for art in arts]
    if ids:
        chosen = list(ids)
    else:
        common = [i for i in val[0] if all(i in set(v) for v in val[1:])]
        chosen = common[:shapes]
    if not chosen:
        raise SystemExit("[oracle_gallery] the artifacts' validation splits have no chair in common")
    for art, v in zip(arts, val):
        missing = [i for i in chosen if i not in set(v)]
        if missing:
            raise SystemExit(f"[oracle_gallery] not in the validation split of {art.root}: {', '.join(missing)}")
    return chosen


def check_same_sources(arts, chosen: list[str]) -> dict:
    """The chosen ids' sources (of the first artifact), asserting that every artifact's data source
    gives each id the same shape (the same `ShapeSource.fingerprint`)."""
    from spodify.data.sources import list_sources

    first = None
    for art in arts:
        by_id = {s.id: s for s in list_sources(data_config(art))}
        srcs = {i: by_id[i] for i in chosen}
        if first is None:
            first, prints = srcs, {i: s.fingerprint() for i, s in srcs.items()}
            continue
        differ = [i for i, s in srcs.items() if s.fingerprint() != prints[i]]
        if differ:
            raise SystemExit(f"[oracle_gallery] {art.root} has other shapes under the ids {', '.join(differ)}")
    return first


def pieces(mesh) -> int:
    """Connected components of a decoded mesh (`spodify.metrics.mesh_components`: collapsed faces
    dropped); 0 for no surface."""
    from spodify.metrics import mesh_components

    if mesh is None or len(mesh.faces) == 0:
        return 0
    return int(mesh_components(mesh)["n_components"])


def compose(rows: list[tuple[list[str], np.ndarray, list[int]]], columns: list[tuple[str, str]], cell: int):
    """The rendered rows ((label lines), (cell, n·cell, 3) image, piece counts) under a header of column
    labels (id, caption), each row labelled on the left, each cell's piece count under it."""
    from PIL import Image, ImageDraw

    n = len(columns)
    f_col, f_sub, f_row, f_cell = (_font(int(s * cell)) for s in (0.075, 0.058, 0.085, 0.07))
    pad = int(0.06 * cell)
    measure = ImageDraw.Draw(Image.new("RGB", (1, 1)))
    widest = max(
        measure.textlength(line, font=f_row if k == 0 else f_sub)
        for lines, _, _ in rows
        for k, line in enumerate(lines)
    )
    left, head, foot = int(widest) + 2 * pad, int(0.24 * cell), int(0.11 * cell)
    W, H = left + n * cell, head + len(rows) * (cell + foot)
    img = Image.new("RGB", (W, H), "white")
    draw = ImageDraw.Draw(img)
    for c, (cid, caption) in enumerate(columns):
        x = left + c * cell + cell // 2
        draw.text((x, int(0.07 * cell)), cid, fill="black", font=f_col, anchor="mm")
        draw.text((x, int(0.16 * cell)), caption, fill=(70, 70, 70), font=f_sub, anchor="mm")
    step = int(0.1 * cell)
    for r, (lines, image, counts) in enumerate(rows):
        y = head + r * (cell + foot)
        img.paste(Image.fromarray(image), (left, y))
        draw.line([(0, y), (W, y)], fill=(215, 215, 215), width=1)
        y0 = y + cell // 2 - step * (len(lines) - 1) // 2
        for k, line in enumerate(lines):
            font, colour = (f_row, "black") if k == 0 else (f_sub, (90, 90, 90))
            draw.text((pad, y0 + k * step), line, fill=colour, font=font, anchor="lm")
        for c, k in enumerate(counts):
            text = "no surface" if k == 0 else ("1 piece" if k == 1 else f"{k} pieces")
            colour = (0, 120, 40) if k == 1 else (190, 20, 20)
            draw.text((left + c * cell + cell // 2, y + cell + foot // 2), text, fill=colour, font=f_cell, anchor="mm")
    return img


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--artifacts", nargs="+", required=True, help="artifact directories, one gallery row each, in this order"
    )
    ap.add_argument(
        "--shapes", type=int, default=8, help="validation chairs shown (the first ones common to every artifact)"
    )
    ap.add_argument(
        "--ids", nargs="+", default=None, help="the validation chairs to show instead (each in every artifact)"
    )
    ap.add_argument("--d", type=int, default=512, help="features decoded (the first d of the stored α)")
    ap.add_argument("--image-size", type=int, default=256, help="pixels per cell")
    ap.add_argument("--no-verify", action="store_true", help="skip checking each artifact's content hash on load")
    ap.add_argument("--out", default="docs/img/oracle_by_resolution.png")
    a = ap.parse_args(argv)

    from tqdm.auto import tqdm

    from spodify.encoder.artifact import SpectralArtifact
    from spodify.encoder.decode import SpectralDecoder
    from spodify.io import atomic_path
    from spodify.viz.render import render_meshes

    t0 = time.perf_counter()
    arts = [SpectralArtifact.load(p, verify=not a.no_verify) for p in a.artifacts]
    labels = [artifact_label(art, a.d) for art in arts]
    for art in arts:
        art.check_d(a.d)
    chosen = choose_ids(arts, a.ids, a.shapes)
    sources = check_same_sources(arts, chosen)
    print(f"[oracle_gallery] {len(chosen)} validation chairs, the same shapes in every artifact: {', '.join(chosen)}")
    for art, label in zip(arts, labels):
        v = art.split_ids("validation")
        pos = [v.index(i) for i in chosen]
        print(
            f"[oracle_gallery]   {label:<24} {art.root.name} ({art.meta['data'].get('num_shapes')} shapes, "
            f"{len(v)} validation): rows {pos}",
            flush=True,
        )

    cell = int(a.image_size)
    columns = [(i, shape_caption(sources[i])) for i in chosen]
    source_meshes = [sources[i].load() for i in chosen]
    source_pieces = [pieces(m) for m in source_meshes]
    rows = [(["source"], render_meshes(source_meshes, None, ncols=len(chosen), image_size=cell), source_pieces)]
    del source_meshes
    table = []
    bar = tqdm(total=len(arts) * len(chosen), desc="oracle decodes", unit="mesh")
    for art, label in zip(arts, labels):
        alpha_all, v = art.rows("validation", a.d)
        alpha = np.stack([alpha_all[v.index(i)] for i in chosen])
        bar.set_postfix_str(f"{label}: loading V_d")
        decoder = SpectralDecoder(art, a.d)  # V_d copied once: 4.3 GB at 256³, d = 512
        bar.set_postfix_str(label)
        meshes, counts = [], []
        for row in alpha:
            mesh = decoder.meshes(row[None])[0]
            meshes.append(mesh)
            counts.append(pieces(mesh))
            bar.update(1)
        del decoder
        gc.collect()  # the V_d copy goes before the next artifact's
        image = render_meshes(meshes, None, ncols=len(chosen), image_size=cell)
        del meshes
        gc.collect()
        n_data = art.meta["data"].get("num_shapes")
        rows.append(([label, art.root.name, f"over {n_data} chairs"], image, counts))
        table.append((label, art.root.name, n_data, counts))
    bar.close()

    out = Path(a.out)
    img = compose(rows, columns, cell)
    with atomic_path(out, ".png") as tmp:
        img.save(tmp, format="PNG")
    print(f"[oracle_gallery] wrote {out} ({img.width}×{img.height}) in {time.perf_counter() - t0:.0f} s")

    n = len(chosen)
    lines = [
        f"| row | artifact | chairs in its data | one piece (of {n}) | pieces per chair ({', '.join(i.split('_')[-1] for i in chosen)}) |",
        "|---|---|---|---|---|",
        f"| source | — | — | {sum(k == 1 for k in source_pieces)} | {' '.join(map(str, source_pieces))} |",
    ]
    for label, name, n_data, counts in table:
        lines.append(f"| {label} | {name} | {n_data} | {sum(k == 1 for k in counts)} | {' '.join(map(str, counts))} |")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
