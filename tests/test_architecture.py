"""The layering rule of docs/architecture.md, checked on the real imports of every module.

Each module under src/spodify belongs to a layer (its first path component: `encoder`,
`diffusion`, `io`, …). A layer may import only the layers listed for it below — the
layers beneath it — and a few third-party frameworks are kept to the layers that need
them. Every import counts, at module level or inside a function (a lazy import that
climbs a layer is still a dependency on it).
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "spodify"

# Which spodify layers each layer may import (besides itself). Keep in step with docs/architecture.md.
_BASE = {"io", "config", "timing"}
_TORCH = _BASE | {"device"}  # the torch layers share spodify.device
ALLOWED: dict[str, set[str]] = {
    "io": set(),
    "timing": set(),
    "config": {"io"},
    "validation": {"io", "config"},
    "entry": {"io", "config"},
    "device": set(),
    "data": _BASE,
    "encoder": _BASE | {"data"},
    "testing": _BASE | {"data", "encoder"},
    "metrics": _TORCH | {"data"},
    "selection": _TORCH | {"data", "encoder", "metrics"},
    "diffusion": _TORCH,
    "baselines": _BASE,
    "viz": _TORCH | {"data", "encoder", "metrics", "selection"},
    "pipeline": _TORCH | {"validation", "data", "encoder", "metrics", "selection", "diffusion", "baselines", "viz"},
    "training": _TORCH | {"validation", "data", "encoder", "metrics", "selection", "diffusion", "baselines", "viz", "pipeline"},
    "__init__": set(),
}

# Third-party frameworks and the layers that may import them.
FRAMEWORKS: dict[str, set[str]] = {
    "lightning": {"training"},
    "hydra": {"entry", "training"},  # entry registers the schemas; training builds by _target_
    "omegaconf": {"config", "pipeline", "training"},
    "matplotlib": {"viz"},
    "pyvista": {"viz"},
    "vtk": {"viz"},
    "PIL": {"viz"},
    "torch": {"device", "metrics", "diffusion", "viz", "pipeline", "training"},
}
# Named exceptions, each with its reason.
EXCEPTIONS: dict[tuple[str, str], str] = {
    ("spodify.encoder.decode", "torch"): "the batched inverse DWT and α V_dᵀ run in torch, on a GPU when there is one",
    ("spodify.encoder.wavelet", "torch"): "LowpassIDWT (the decoder's inverse) and idwt_lowpass_torch, imported inside their methods",
}


def _module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _layer(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def _imports(text: str, module: str, is_package: bool = False) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import in a module's source, relative ones resolved."""
    package = module if is_package else module.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")
                name = ".".join(parts[: len(parts) - node.level + 1] + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            out.append((node.lineno, name))
            if name == "spodify":  # from spodify import x: x may be a layer
                out += [(node.lineno, f"spodify.{a.name}") for a in node.names]
    return out


def _violations(module: str, imports: list[tuple[int, str]]) -> list[str]:
    layer = _layer(module)
    problems = []
    for line, name in imports:
        top = name.split(".")[0]
        if top == "spodify" and name != "spodify":
            target = _layer(name)
            if target != layer and target not in ALLOWED[layer]:
                problems.append(f"{module}:{line} imports {name} ({layer} may import {sorted(ALLOWED[layer]) or 'nothing'})")
        elif top in FRAMEWORKS and layer not in FRAMEWORKS[top] and (module, top) not in EXCEPTIONS:
            problems.append(f"{module}:{line} imports {name} (only {sorted(FRAMEWORKS[top])} may)")
    return problems


MODULES = sorted(PACKAGE.rglob("*.py"))


def test_every_module_has_a_layer():
    layers = {_layer(_module_name(p)) for p in MODULES}
    assert layers <= set(ALLOWED), f"layers without a rule: {sorted(layers - set(ALLOWED))} (add them here and to docs/architecture.md)"


def test_no_layer_imports_a_layer_above_it():
    problems = []
    for path in MODULES:
        module = _module_name(path)
        problems += _violations(module, _imports(path.read_text(), module, path.name == "__init__.py"))
    assert not problems, "layering broken (docs/architecture.md):\n" + "\n".join(problems)


@pytest.mark.parametrize(
    "module, text",
    [
        ("spodify.encoder.limiter", "from spodify.viz.pictures import plot\n"),  # the encoder draws
        ("spodify.encoder.limiter", "import torch\n"),  # the encoder needs torch
        ("spodify.selection", "def f():\n    from .pipeline.prepare import prepare_artifact\n"),  # a lazy, relative climb
        ("spodify.encoder.decode", "from ..viz import render\n"),
        ("spodify.diffusion.sampling", "def f():\n    import lightning.pytorch as pl\n"),  # inference needs Lightning
        ("spodify.data.sources", "from spodify import encoder\n"),
    ],
)
def test_the_checker_catches_a_break(module, text):
    assert _violations(module, _imports(text, module))


def test_the_schemas_and_diffusion_load_no_hydra():
    """`spodify.config` (every schema) and `spodify.diffusion` (inference) import without Hydra: only
    `spodify.entry` (registration) and `training` (instantiate) load it."""
    code = (
        "import sys\n"
        "import spodify.config, spodify.validation, spodify.diffusion.generator, spodify.diffusion.sampling, spodify.diffusion.loss\n"
        "import spodify.diffusion.denoiser, spodify.diffusion.normalize, spodify.diffusion.targets, spodify.metrics\n"
        "assert 'hydra' not in sys.modules, 'hydra imported by the schemas or diffusion'\n"
        "import spodify.entry\n"
        "assert 'hydra' in sys.modules\n"
    )
    _run_fresh(code)


def _run_fresh(code: str) -> None:
    """Run `code` in a fresh interpreter (nothing imported yet); its assertions fail the test."""
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]


def test_encoder_needs_no_torch_and_inference_no_lightning():
    """Importing the encoder (but decode) loads no torch; loading a generator and generate.py's body loads no Lightning."""
    code = (
        "import sys\n"
        "import spodify.encoder.encode, spodify.encoder.artifact, spodify.encoder.store, spodify.selection, spodify.pipeline.prepare\n"
        "assert 'torch' not in sys.modules, 'torch imported by the encoder'\n"
        "import spodify.diffusion.generator, spodify.pipeline.generate\n"
        "assert not any(m.split('.')[0] in ('lightning', 'pytorch_lightning') for m in sys.modules), 'Lightning imported for inference'\n"
    )
    _run_fresh(code)


@pytest.mark.parametrize("path", ["benchmarks"])
def test_benchmarks_import_the_installed_package(path):
    """No sys.path edits and no imports from tests/ in benchmarks/."""
    root = PACKAGE.parents[1] / path
    for f in sorted(root.glob("*.py")):
        text = f.read_text()
        assert "sys.path" not in text, f"{f.name} edits sys.path"
        imported = {name.split(".")[0] for _, name in _imports(text, f"benchmarks.{f.stem}")}
        assert not imported & {"tests", "conftest"}, f"{f.name} imports from tests/"
