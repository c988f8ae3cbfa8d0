"""The design card's boundaries, and the layers inside ``pipeline/``.

pipeline/ stays pure computation; widgets/ never import app/. Inside pipeline/ a package imports
only the packages allowed below it (see ``pipeline/__init__.py``), and the physics and
reinforcement-learning libraries live in ``pipeline/synthesis/`` alone.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = {
    "pipeline": {
        "PySide6",
        "shiboken6",
        "qtpy",
        "pyvista",
        "pyvistaqt",
        "vtk",
        "vtkmodules",
        "app",
        "widgets",
    },
    "widgets": {"app"},
}


#: What each package of pipeline/ may import from pipeline/ (itself included).
PIPELINE_LAYERS = {
    "core": {"core"},
    "data": {"core", "data"},
    "reconstruction": {"core", "data", "reconstruction"},
    "synthesis": {"core", "data", "synthesis"},
    "synthetic": {"core", "data", "reconstruction", "synthetic", "process", "stages"},
    "process": {"core", "data", "reconstruction", "synthesis", "stages"},
    "stages": {"core", "data", "reconstruction", "synthesis"},
    "synthesis_eval": {"core", "data", "reconstruction", "synthesis", "synthetic"},
}
#: Physics and learning libraries, allowed only inside pipeline/synthesis/.
SYNTHESIS_ONLY = {"mujoco", "mujoco_mjx", "dm_control", "gymnasium", "gym", "stable_baselines3"}


def imported_modules(source: str) -> set[str]:
    """Dotted module names that ``source`` imports anywhere (functions included)."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
            if node.module == "pipeline":
                names.update(f"pipeline.{alias.name}" for alias in node.names)
    return names


def imported_top_modules(source: str) -> set[str]:
    """Top-level package names that ``source`` imports anywhere (functions included)."""
    return {name.split(".")[0] for name in imported_modules(source)}


def layer_violations(relative: Path, source: str) -> list[str]:
    """Why the module at ``relative`` (from the repository root) breaks the layering, if it does."""
    top = relative.parts[0]
    problems = [
        f"{relative} imports {name} (only pipeline/synthesis/ may)"
        for name in sorted(imported_top_modules(source) & SYNTHESIS_ONLY)
        if relative.parts[:2] != ("pipeline", "synthesis")
    ]
    if top != "pipeline" or len(relative.parts) < 2:
        return problems
    layer = relative.parts[1] if len(relative.parts) > 2 else Path(relative.parts[1]).stem
    allowed = PIPELINE_LAYERS.get(layer, set())
    for name in sorted(imported_modules(source)):
        parts = name.split(".")
        if parts[0] == "pipeline" and len(parts) > 1 and parts[1] not in allowed:
            problems.append(f"{relative} ({layer}) imports {name}")
    return problems


@pytest.mark.parametrize(
    ("relative", "source"),
    [
        ("pipeline/reconstruction/sync.py", "from pipeline.synthesis.retrieval import x\n"),
        ("pipeline/synthesis/retrieval.py", "def f():\n    import pipeline.reconstruction.sync\n"),
        ("pipeline/core/piano.py", "from pipeline.data.session import Session\n"),
        ("pipeline/core/piano.py", "from pipeline import process\n"),
        ("pipeline/data/session.py", "from pipeline.synthetic import demo\n"),
        ("pipeline/reconstruction/fitting.py", "import mujoco\n"),
        ("app/main_window.py", "from mujoco import MjModel\n"),
        ("pipeline/newpackage/x.py", "from pipeline.core import piano\n"),
    ],
)
def test_the_layer_checker_catches(relative, source):
    assert layer_violations(Path(relative), source) != []


def test_the_layer_checker_allows_what_the_layers_allow():
    assert layer_violations(Path("pipeline/synthesis/physics.py"), "import mujoco\n") == []
    allowed = "from pipeline.core.piano import GRAND\nfrom pipeline.data.session import S\n"
    assert layer_violations(Path("pipeline/reconstruction/sync.py"), allowed) == []


def test_every_module_keeps_its_layer():
    offenders = []
    for package in ("pipeline", "app", "widgets", "benchmarks", "scripts"):
        for path in sorted((ROOT / package).rglob("*.py")):
            relative = path.relative_to(ROOT)
            offenders += layer_violations(relative, path.read_text(encoding="utf-8"))
    assert offenders == []


def test_every_pipeline_package_has_a_layer():
    packages = {p.name for p in (ROOT / "pipeline").iterdir() if (p / "__init__.py").exists()}
    modules = {p.stem for p in (ROOT / "pipeline").glob("*.py") if p.name != "__init__.py"}
    assert packages | modules <= set(PIPELINE_LAYERS)


def test_the_checker_sees_lazy_and_dotted_imports():
    source = "def f():\n    from PySide6.QtCore import Qt\nimport vtkmodules.all as v\n"
    assert imported_top_modules(source) == {"PySide6", "vtkmodules"}


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_package_imports_nothing_forbidden(package):
    offenders = []
    for path in sorted((ROOT / package).rglob("*.py")):
        bad = imported_top_modules(path.read_text(encoding="utf-8")) & FORBIDDEN[package]
        offenders += [f"{path.relative_to(ROOT)} imports {name}" for name in sorted(bad)]
    assert offenders == []


def test_importing_every_pipeline_module_loads_no_gui_or_rendering():
    modules = sorted(
        "pipeline." + ".".join(path.relative_to(ROOT / "pipeline").with_suffix("").parts)
        for path in (ROOT / "pipeline").rglob("*.py")
        if path.name != "__init__.py"
    )
    script = (
        "import importlib, sys\n"
        f"for name in {modules!r}: importlib.import_module(name)\n"
        f"forbidden = {sorted(FORBIDDEN['pipeline'])!r}\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in forbidden)\n"
        "print(','.join(bad))\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, check=True
    )
    assert result.stdout.strip() == ""
