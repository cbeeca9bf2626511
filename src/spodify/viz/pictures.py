"""Pictures of a spectral artifact: DWT bases, the α distribution, the diffusion map.

The supplement's "Training Data" figures, written as PNGs into the artifact directory:

  basis.png          columns 1–4 of V and a high one (99, or the rank if smaller), each
                     mapped back by the inverse DWT and marching cubes (`basis_meshes`)
  alpha_pca.png      PCA of the fit shapes' α; the projected (held-out and unselected)
                     shapes' α = C V mapped into the same PCA space (the paper's PCA figure)
  alpha_tsne.png     t-SNE of all α together (fit and projected), perplexity adapted to N
  diffusion_map.png  first two diffusion coordinates coloured by cluster (written by
                     `spodify.selection` for `data.select=cluster`)

How a basis vector is shown. A column v_k of V is a coefficient vector around 0, not a
shape; its inverse DWT f_k = IDWT(v_k) (R³) is a signed field. Each column of basis.png
shows v_k four ways, top to bottom, with f̃_k = f_k − median(f_k) (the median is the
value over most of the cube; it matters for v_1, which is one-signed because with the
paper's k = 1 the limited field never reaches 0 inside the cube):
  1. the lobe f̃_k < ½ min f̃_k: where adding v_k adds material (fields are negative
     inside, so a negative coefficient direction grows the interior),
  2. the lobe f̃_k > ½ max f̃_k: where adding v_k removes material,
  3.–4. the fit shapes with the lowest and the highest α_k: what the mode v_k separates.
Rows 1–2 use a level per side (½ of that side's extreme), so a lobe shows even when the
other side dominates. Why not "mean shape ± t·s_k·v_k" (available as modes="mean";
s_k = std of α_k, mean shape ᾱ Vᵀ)? With the paper's k = 1 the limited field of a
thin part is only ~0.01–0.02 below the surface level −½ (measured on the procedural
chairs at R = 32: the mean fit row's minimum is −0.5003), while one standard deviation
along v_2 moves it by up to 0.055: the decoded surfaces vanish or burst, and the
picture shows the limiter's margin, not the mode.
Rows 1–2 carry eight small cubes at the corners of the normalised cube [−½, ½]³, so
every lobe is drawn in the same frame and scale (the renderer fits each cell to its mesh).
Row 1 of v_1 is the "average interior" (v_1 is close to the normalised mean row).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Sequence

import numpy as np
import trimesh

from spodify.encoder.artifact import SpectralArtifact
from spodify.viz.figures import new_figure, save_png

log = logging.getLogger(__name__)

__all__ = [
    "PICTURES",
    "alpha_pca",
    "basis_columns",
    "basis_meshes",
    "plot_alpha_pca",
    "plot_alpha_tsne",
    "plot_diffusion_map",
    "tsne_perplexity",
    "tsne_rows",
    "write_artifact_pictures",
    "write_basis_picture",
]

FIT_STYLE = dict(marker="*", s=70, color="tab:blue", edgecolor="none", label="fit (α = UΣ)")
PROJ_STYLE = dict(marker="o", s=22, color="tab:red", edgecolor="none", alpha=0.75)


# --------------------------------------------------------------------------- #
# DWT bases
# --------------------------------------------------------------------------- #
def basis_columns(rank: int, high: int = 99) -> list[int]:
    """1-based columns to show: 1..4 (as far as the rank goes) and `high` (or the rank)."""
    cols = [k for k in (1, 2, 3, 4) if k <= rank]
    top = min(high, rank)
    if top not in cols:
        cols.append(top)
    return cols


def _corner_markers(size: float = 0.02) -> trimesh.Trimesh:
    parts = []
    for x in (-0.5, 0.5):
        for y in (-0.5, 0.5):
            for z in (-0.5, 0.5):
                c = np.array([x, y, z]) - np.sign([x, y, z]) * size / 2
                parts.append(trimesh.creation.box((size,) * 3, trimesh.transformations.translation_matrix(c)))
    return trimesh.util.concatenate(parts)


def _framed(mesh: trimesh.Trimesh | None) -> trimesh.Trimesh | None:
    return None if mesh is None else trimesh.util.concatenate([mesh, _corner_markers()])


def _columns_and_mean(artifact: SpectralArtifact, cols0: Sequence[int], block: int = 1 << 16) -> tuple[np.ndarray, np.ndarray]:
    """V[:, cols0] (m, len) and the mean fit row ᾱ Vᵀ (m,), in one pass over V's rows."""
    V = artifact.basis()
    abar = artifact.features.mean(axis=0)
    m = V.shape[0]
    cols = np.empty((m, len(cols0)), dtype=np.float64)
    mean = np.empty(m, dtype=np.float64)
    for a in range(0, m, block):
        b = min(m, a + block)
        Vb = np.asarray(V[a:b], dtype=np.float64)
        cols[a:b] = Vb[:, list(cols0)]
        mean[a:b] = Vb @ abar
    return cols, mean


def basis_meshes(
    artifact: SpectralArtifact,
    columns: Sequence[int] | None = None,
    lobe: float = 0.5,
    modes: str = "extremes",
    spread: float = 1.0,
) -> tuple[list[trimesh.Trimesh | None], list[str], int]:
    """Meshes for basis.png, row-major with len(columns) per row (see the module doc).

    Returns (meshes, titles, ncols); `columns` are 1-based indices into V (default
    `basis_columns(rank)`); `lobe` is each lobe's iso-level as a fraction of that
    side's extreme of f̃_k. Rows 3–4: with `modes="extremes"` the fit shapes with the
    lowest and highest α_k (decoded from their α); with `modes="mean"` the mean shape
    ∓ `spread` standard deviations of α_k along v_k (titles say "sd": the renderer's
    font has no σ). Lobe meshes lie in the normalised cube (with its corner markers);
    None where a level is not crossed.
    """
    from spodify.encoder.decode import coefficients_to_field, decode_coefficients, decode_features, field_to_mesh

    if modes not in ("extremes", "mean"):
        raise ValueError(f"modes must be 'extremes' or 'mean', got {modes!r}")
    cols = list(columns) if columns is not None else basis_columns(artifact.rank)
    for k in cols:
        artifact.check_d(k)
    settings, shape = artifact.meta["row_settings"], artifact.coeff_shape
    Vk, mean = _columns_and_mean(artifact, [k - 1 for k in cols])
    neg, pos = [], []
    for j in range(len(cols)):
        f = coefficients_to_field(Vk[:, j], settings, shape)
        f = f - np.median(f)  # the background level (v_1 is one-signed: the limiter never reaches 0 in the cube)
        lo_side, hi_side = float(-f.min()), float(f.max())
        neg.append(_framed(field_to_mesh(f, -lobe * lo_side)) if lo_side > 0 else None)
        pos.append(_framed(field_to_mesh(-f, -lobe * hi_side)) if hi_side > 0 else None)
    alpha = artifact.features
    if modes == "extremes":
        order = [int(np.argmin(alpha[:, k - 1])) for k in cols] + [int(np.argmax(alpha[:, k - 1])) for k in cols]
        rows = decode_features(alpha[order], artifact, progress=False)
        ids = [artifact.ids[i] for i in order]
        titles_modes = [f"min a{k}: {i}" for k, i in zip(cols, ids[: len(cols)])] + [f"max a{k}: {i}" for k, i in zip(cols, ids[len(cols) :])]
    else:
        s = alpha.std(axis=0) if len(alpha) > 1 else np.abs(alpha[0])
        steps = [spread * float(s[k - 1]) * Vk[:, j] for j, k in enumerate(cols)]
        rows = decode_coefficients(np.stack([mean - st for st in steps] + [mean + st for st in steps]), settings, shape)
        t = f"{spread:g}sd"
        titles_modes = [f"mean - {t} v{k}" for k in cols] + [f"mean + {t} v{k}" for k in cols]
    titles = [f"v{k} < {lobe:g} min" for k in cols] + [f"v{k} > {lobe:g} max" for k in cols] + titles_modes
    return neg + pos + list(rows), titles, len(cols)


def write_basis_picture(artifact: SpectralArtifact, path: str | Path, columns: Sequence[int] | None = None, image_size: int = 224) -> Path:
    """basis.png: `basis_meshes` rendered with `spodify.viz.render.render_meshes`."""
    from spodify.viz.render import render_meshes

    meshes, titles, ncols = basis_meshes(artifact, columns)
    render_meshes(meshes, path, ncols=ncols, titles=titles, image_size=image_size)
    return Path(path)


# --------------------------------------------------------------------------- #
# α space
# --------------------------------------------------------------------------- #
def alpha_pca(fit: np.ndarray, projected: np.ndarray, n_components: int = 2):
    """PCA fitted on the fit shapes' α only; the projected α mapped by the same transform.

    Returns (fit_2d (n_fit, c), projected_2d (n_proj, c), explained_variance_ratio (c,)),
    c = min(n_components, n_fit, dim).
    """
    from sklearn.decomposition import PCA

    fit = np.atleast_2d(np.asarray(fit, dtype=np.float64))
    c = max(1, min(n_components, fit.shape[0], fit.shape[1]))
    pca = PCA(n_components=c, svd_solver="full").fit(fit)
    proj = np.asarray(projected, dtype=np.float64).reshape(-1, fit.shape[1])
    return pca.transform(fit), (pca.transform(proj) if len(proj) else np.zeros((0, c))), pca.explained_variance_ratio_


PROJECTED_GROUPS = (("projected", "o"), ("validation", "^"), ("test", "v"))


def projected_rows(artifact: SpectralArtifact) -> np.ndarray:
    """α of every row outside the basis (projected, validation, test splits, in that order)."""
    return np.concatenate([artifact.rows(s)[0] for s, _ in PROJECTED_GROUPS])


def _projected_groups(artifact: SpectralArtifact) -> list[tuple[slice, str, str]]:
    """(rows of projected_rows(artifact), label, marker) of each non-empty split outside the basis."""
    groups, start = [], 0
    for split, marker in PROJECTED_GROUPS:
        n = artifact.num_rows(split)
        if n:
            groups.append((slice(start, start + n), f"{split}, projected α = C V ({n})", marker))
        start += n
    return groups


def _scatter_groups(ax, fit2: np.ndarray, proj2: np.ndarray, groups) -> None:
    def xy(a):
        return a[:, 0], (a[:, 1] if a.shape[1] > 1 else np.zeros(len(a)))

    for sl, label, marker in groups:
        ax.scatter(*xy(proj2[sl]), label=label, **{**PROJ_STYLE, "marker": marker})
    ax.scatter(*xy(fit2), **{**FIT_STYLE, "label": f"fit, α = UΣ ({len(fit2)})"})
    ax.legend(loc="best", fontsize=8, framealpha=0.85)


def plot_alpha_pca(artifact: SpectralArtifact, path: str | Path) -> Path:
    """alpha_pca.png: the paper's PCA figure (fit: blue stars, projected: red)."""
    fit2, proj2, ratio = alpha_pca(artifact.features, projected_rows(artifact))
    fig = new_figure((6.0, 5.0))
    ax = fig.add_subplot(1, 1, 1)
    _scatter_groups(ax, fit2, proj2, _projected_groups(artifact))
    ax.set_xlabel(f"PC 1 ({100 * ratio[0]:.1f} % of fit variance)")
    ax.set_ylabel(f"PC 2 ({100 * ratio[1]:.1f} %)" if len(ratio) > 1 else "PC 2")
    ax.set_title(f"PCA of α (rank {artifact.rank}); PCA fitted on the fit shapes only", fontsize=9)
    fig.tight_layout()
    return save_png(fig, path)


def tsne_perplexity(n: int) -> float:
    """Perplexity for n points: 30 (sklearn's default) capped at (n − 1)/3, at least 2."""
    return float(max(2.0, min(30.0, (n - 1) / 3.0)))


def tsne_rows(artifact: SpectralArtifact, max_points: int = 3000, seed: int = 0) -> tuple[np.ndarray, int, list, int]:
    """The α rows alpha_tsne.png embeds: every fit row, then the projected ones, at most max_points
    in all (a random subset of the projected rows beyond that). Returns (rows (N, r), number of fit
    rows first, the projected groups as (row indices into rows[n_fit:], label, marker), total rows)."""
    fit, proj = artifact.features, projected_rows(artifact)
    groups = _projected_groups(artifact)
    total = len(fit) + len(proj)
    if total > max_points:  # t-SNE costs minutes at 10k shapes
        keep = np.sort(np.random.default_rng(seed).choice(len(proj), min(max(0, max_points - len(fit)), len(proj)), replace=False))
        proj = proj[keep]
        groups = [(np.flatnonzero((keep >= sl.start) & (keep < sl.stop)), label, marker) for sl, label, marker in groups]
    return (np.concatenate([fit, proj]) if len(proj) else fit), len(fit), groups, total


def plot_alpha_tsne(artifact: SpectralArtifact, path: str | Path, seed: int = 0, max_points: int = 3000) -> Path | None:
    """alpha_tsne.png: t-SNE of fit and projected α together (`tsne_rows`: at most max_points);
    None if fewer than 5 shapes."""
    from sklearn.manifold import TSNE

    allx, n_fit, groups, total = tsne_rows(artifact, max_points, seed)
    if len(allx) < 5:
        log.info("pictures: t-SNE skipped (%d shapes)", len(allx))
        return None
    perp = tsne_perplexity(len(allx))
    Y = TSNE(n_components=2, perplexity=perp, init="pca", random_state=seed).fit_transform(allx)
    fig = new_figure((6.0, 5.0))
    ax = fig.add_subplot(1, 1, 1)
    _scatter_groups(ax, Y[:n_fit], Y[n_fit:], groups)
    shown = f"{len(allx)} shapes" if len(allx) == total else f"a random {len(allx)} of {total} shapes, every fit row among them"
    ax.set_title(f"t-SNE of α (perplexity {perp:.1f}, {shown})", fontsize=9)
    ax.set_xticks([])
    ax.set_yticks([])
    fig.tight_layout()
    return save_png(fig, path)


# --------------------------------------------------------------------------- #
# diffusion map
# --------------------------------------------------------------------------- #
def plot_diffusion_map(
    coordinates: np.ndarray,
    labels: np.ndarray,
    representatives: Sequence[int],
    path: str | Path,
    eigenvalues: np.ndarray | None = None,
) -> Path:
    """diffusion_map.png: (λ1ψ1, λ2ψ2) of every candidate coloured by cluster, representatives as stars."""
    Z = np.asarray(coordinates, dtype=np.float64)
    y = Z[:, 1] if Z.shape[1] > 1 else np.zeros(len(Z))
    labels = np.asarray(labels)
    reps = np.asarray(representatives, dtype=int)
    ncl = int(labels.max()) + 1 if len(labels) else 1
    from matplotlib import colormaps

    cmap = colormaps["tab20" if ncl > 10 else "tab10"]
    colors = cmap(labels % cmap.N)
    fig = new_figure((6.0, 5.0))
    ax = fig.add_subplot(1, 1, 1)
    ax.scatter(Z[:, 0], y, c=colors, s=18, edgecolor="none", alpha=0.8)
    ax.scatter(Z[reps, 0], y[reps], c=colors[reps], s=160, marker="*", edgecolor="black", linewidth=0.7,
               label=f"representatives ({len(reps)})")
    lam = "" if eigenvalues is None else f" (λ1={eigenvalues[0]:.3f}" + (f", λ2={eigenvalues[1]:.3f})" if len(eigenvalues) > 1 else ")")
    ax.set_xlabel("λ1 ψ1")
    ax.set_ylabel("λ2 ψ2")
    ax.set_title(f"diffusion map of {len(Z)} candidates, {ncl} k-means clusters{lam}", fontsize=9)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    return save_png(fig, path)


# --------------------------------------------------------------------------- #
# everything for an artifact
# --------------------------------------------------------------------------- #
PICTURES = ("basis", "alpha_pca", "alpha_tsne", "diffusion_map")


def write_artifact_pictures(
    artifact: SpectralArtifact | str | Path,
    out_dir: str | Path | None = None,
    which: Sequence[str] = PICTURES,
) -> dict[str, Path]:
    """Write basis.png, alpha_pca.png, alpha_tsne.png (and diffusion_map.png from a
    selection.json in the artifact when it is missing) into `out_dir` (default: the
    artifact directory); `which` picks a subset. Returns {name: path} of what exists
    afterwards; a picture that fails (e.g. no off-screen rendering on this machine) is
    logged and left out, never raised.
    """
    unknown = set(which) - set(PICTURES)
    if unknown:
        raise ValueError(f"unknown pictures {sorted(unknown)}; choose from {PICTURES}")
    art = artifact if isinstance(artifact, SpectralArtifact) else SpectralArtifact.load(artifact)
    out = Path(out_dir) if out_dir is not None else Path(art.root)
    out.mkdir(parents=True, exist_ok=True)
    written: dict[str, Path] = {}

    def attempt(name: str, fn) -> None:
        try:
            p = fn()
        except Exception as exc:  # pictures are diagnostics: never stop the pipeline
            log.warning("pictures: %s not written: %s: %s", name, type(exc).__name__, exc)
            return
        if p is not None:
            written[name] = Path(p)

    if "basis" in which:
        attempt("basis", lambda: write_basis_picture(art, out / "basis.png"))
    if "alpha_pca" in which:
        attempt("alpha_pca", lambda: plot_alpha_pca(art, out / "alpha_pca.png"))
    if "alpha_tsne" in which:
        attempt("alpha_tsne", lambda: plot_alpha_tsne(art, out / "alpha_tsne.png"))
    sel = Path(art.root) / "selection.json"
    dm = out / "diffusion_map.png"
    if "diffusion_map" not in which:
        pass
    elif dm.exists():
        written["diffusion_map"] = dm
    elif sel.exists():
        def from_selection():
            rec = json.loads(sel.read_text())
            if "embedding" not in rec:
                return None
            return plot_diffusion_map(np.asarray(rec["embedding"]), np.asarray(rec["labels"]), rec["representative_index"], dm,
                                      eigenvalues=np.asarray(rec["eigenvalues"]))

        attempt("diffusion_map", from_selection)
    return written
