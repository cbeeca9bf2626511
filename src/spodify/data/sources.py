"""Where shapes come from: a list of `ShapeSource`s for a data config.

Sources are small picklable records (sent to worker processes). Each has a stable
`id` (used for file names and artifact rows) and a `fingerprint` that changes when
the shape's content changes (file bytes, or the generator's parameters and version),
so a store row is never reused for a changed shape.

Each source also has a `category` (its label): the procedural family, the ShapeNet synset, the
ModelNet class, a folder's first-level subfolder ("" for files directly in the root), or a multi
root's folder name. `category_names` lists a data set's categories in their label order.

Layouts:
  folder    any mesh file below root (obj, off, ply, stl, glb), recursively
  multi     several procedural families (data.families, num_shapes each) and/or folders
            (data.roots), one category each; ids are prefixed with the category where needed
  shapenet  v1 <synset>/<model>/model.obj, v2 <synset>/<model>/models/model_normalized.obj
  modelnet  <class>/{train,test}/*.off
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import trimesh

from spodify.data.meshio import MESH_SUFFIXES, load_mesh, validate_mesh


@dataclass(frozen=True)
class ShapeSource:
    """One shape: a mesh file, or a procedural (family, index, seed)."""

    id: str
    path: Optional[str] = None
    family: Optional[str] = None
    index: int = 0
    seed: int = 0
    category: str = ""

    def load(self) -> trimesh.Trimesh:
        """The mesh, validated; raises MeshError with the reason (a file), or
        spodify.data.procedural.ProceduralError (an embedded shape that cannot be built)."""
        if self.path is not None:
            return load_mesh(self.path)
        from spodify.data.procedural import generate_shape

        # a ProceduralError is our bug, not bad data: it propagates and stops the run
        return validate_mesh(generate_shape(self.family, self.index, self.seed), self.id)

    def fingerprint(self) -> str:
        """sha256 of the file bytes, or of the generator parameters and version."""
        h = hashlib.sha256()
        if self.path is not None:
            try:
                with open(self.path, "rb") as fh:
                    for block in iter(lambda: fh.read(1 << 20), b""):
                        h.update(block)
            except OSError as exc:
                h.update(f"unreadable:{exc}".encode())
        else:
            from spodify.data.procedural import PROCEDURAL_VERSION, shape_params

            params = shape_params(self.family, self.index, self.seed)
            h.update(json.dumps([PROCEDURAL_VERSION, self.family, params], sort_keys=True).encode())
        return h.hexdigest()

    @property
    def label(self) -> str:
        return self.path or self.id


def _unique_ids(paths: list[Path], root: Path) -> list[str]:
    """File stems where unique, else the relative path joined with '__'."""
    stems = [p.stem for p in paths]
    dup = {s for s in stems if stems.count(s) > 1}
    out = []
    for p, s in zip(paths, stems):
        out.append("__".join(p.relative_to(root).with_suffix("").parts) if s in dup else s)
    return out


def _require_root(root: Optional[str], kind: str) -> Path:
    if not root:
        raise ValueError(f"data.root is required for data source '{kind}'")
    path = Path(root).expanduser()
    if not path.is_dir():
        raise FileNotFoundError(f"data.root={root!r} is not a directory (data source '{kind}')")
    return path


def folder_sources(root: str) -> list[ShapeSource]:
    base = _require_root(root, "folder")
    paths = sorted(p for p in base.rglob("*") if p.suffix.lower() in MESH_SUFFIXES and p.is_file())
    if not paths:
        raise FileNotFoundError(f"no mesh files ({', '.join(MESH_SUFFIXES)}) below {base}")
    return [ShapeSource(id=i, path=str(p), category=_subfolder(p, base)) for i, p in zip(_unique_ids(paths, base), paths)]


def _subfolder(path: Path, root: Path) -> str:
    """The first-level subfolder of root that holds path ("" for a file directly in root)."""
    parts = path.relative_to(root).parts
    return parts[0] if len(parts) > 1 else ""


def shapenet_sources(root: str, categories: list[str]) -> list[ShapeSource]:
    base = _require_root(root, "shapenet")
    out = []
    for synset in sorted(p for p in base.iterdir() if p.is_dir()):
        if categories and synset.name not in categories:
            continue
        for model in sorted(p for p in synset.iterdir() if p.is_dir()):
            for rel in ("models/model_normalized.obj", "model.obj"):
                if (model / rel).is_file():
                    out.append(ShapeSource(id=f"{synset.name}_{model.name}", path=str(model / rel), category=synset.name))
                    break
    if not out:
        raise FileNotFoundError(f"no ShapeNet models (<synset>/<model>/model.obj or models/model_normalized.obj) below {base}")
    return out


def modelnet_sources(root: str, categories: list[str], split: str) -> list[ShapeSource]:
    base = _require_root(root, "modelnet")
    if split not in ("train", "test", "all"):
        raise ValueError(f"data.split must be train, test or all, got {split!r}")
    splits = ("train", "test") if split == "all" else (split,)
    out = []
    for cls in sorted(p for p in base.iterdir() if p.is_dir()):
        if categories and cls.name not in categories:
            continue
        for s in splits:
            for f in sorted((cls / s).glob("*.off")):
                out.append(ShapeSource(id=f"{cls.name}_{s}_{f.stem}" if split == "all" else f.stem, path=str(f), category=cls.name))
    if not out:
        raise FileNotFoundError(f"no ModelNet meshes (<class>/{{train,test}}/*.off) below {base}")
    return out


def procedural_sources(family: str, num_shapes: int, seed: int) -> list[ShapeSource]:
    from spodify.data.procedural import FAMILIES

    if family not in FAMILIES:
        raise ValueError(f"unknown procedural family {family!r}; choose one of {', '.join(FAMILIES)}")
    return [ShapeSource(id=f"{family}_{i:05d}", family=family, index=i, seed=seed, category=family) for i in range(num_shapes)]


def multi_sources(families, roots, num_shapes: int, seed: int, max_shapes: Optional[int] = None) -> list[ShapeSource]:
    """Several categories: num_shapes shapes of each procedural family (labelled by the family), then
    every mesh below each root (labelled by the root's folder name; ids prefixed with it), each
    category capped at max_shapes. Two roots with the same folder name are an error."""
    out: list[ShapeSource] = []
    for fam in families:
        out += procedural_sources(fam, num_shapes, seed)[: max_shapes or None]
    names = set(families)
    for root in roots:
        base = _require_root(root, "multi")
        name = base.resolve().name
        if name in names:
            raise ValueError(f"data.roots: two categories named {name!r} (a family or another root's folder name); rename a folder")
        names.add(name)
        srcs = folder_sources(str(base))[: max_shapes or None]
        out += [ShapeSource(id=f"{name}__{s.id}", path=s.path, category=name) for s in srcs]
    if not out:
        raise ValueError("data.source=multi needs data.families and/or data.roots")
    return out


def category_names(sources: list[ShapeSource]) -> list[str]:
    """The categories of a list of sources in label order: first appearance (the order of data.families
    and data.roots for multi, sorted by the listing order for the folder sources)."""
    seen: dict[str, None] = {}
    for s in sources:
        seen.setdefault(s.category, None)
    return list(seen)


def list_sources(data) -> list[ShapeSource]:
    """All shapes of a DataConfig, in a deterministic order, capped by data.max_shapes (per category for multi)."""
    if data.source == "multi":
        return multi_sources(list(getattr(data, "families", []) or []), list(getattr(data, "roots", []) or []), data.num_shapes,
                             data.seed, data.max_shapes)
    if data.source == "procedural":
        out = procedural_sources(data.family, data.num_shapes, data.seed)
    elif data.source == "folder":
        out = folder_sources(data.root)
    elif data.source == "shapenet":
        out = shapenet_sources(data.root, list(data.categories))
    elif data.source == "modelnet":
        out = modelnet_sources(data.root, list(data.categories), data.split)
    else:
        raise ValueError(f"unknown data.source {data.source!r}; choose procedural, folder, shapenet, modelnet or multi")
    return out[: data.max_shapes] if data.max_shapes else out
