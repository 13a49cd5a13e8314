"""The direction of imports is the architecture (DESIGN §2): every import of the product,
function-level ones included, read from the source.

* the core (``nearfield``) imports no stage, not the facade and not the orchestration layer;
* the stages (``nearfield.acquire``, ``.process``, ``.render``) do not import the facade or
  the orchestration layer (``nearfield.app``), and ``process`` / ``render`` do not import ``acquire``;
* the facade for Mitsuba users (``nearfield.mitsuba``, a file of the core's folder) sits
  above the render stage: it may import the core and ``render``, not ``acquire``,
  ``process`` or the orchestration layer;
* no ``_private`` name of one file is imported into, or read as ``module._name`` from, another.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
#: folder → the package it installs as
PACKAGES = {"nearfield": "nearfield", "acquire": "nearfield.acquire", "process": "nearfield.process",
            "render": "nearfield.render", "app": "nearfield.app"}
STAGES = ("nearfield.acquire", "nearfield.process", "nearfield.render")
#: modules of the core's folder that are a layer above the stages
FACADES = ("nearfield.mitsuba",)
LAYER_OF = {"nearfield.app": "app", **{f: "facade" for f in FACADES}, **{s: "stage" for s in STAGES}}


def _files(root: Path = ROOT):
    for folder, pkg in PACKAGES.items():
        base = root / folder
        if not base.is_dir():
            continue
        for f in sorted(base.rglob("*.py")):
            parts = f.relative_to(base).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            yield f, ".".join((pkg, *parts)), f.name == "__init__.py"


def _layer(module: str) -> str | None:
    """'core', 'stage:<name>', 'facade', 'app' or None (not ours)."""
    if module != "nearfield" and not module.startswith("nearfield."):
        return None
    for pkg, kind in LAYER_OF.items():
        if module == pkg or module.startswith(pkg + "."):
            return kind if kind in ("app", "facade") else f"stage:{pkg.rsplit('.', 1)[1]}"
    return "core"


def _imports(path: Path, module: str, is_pkg: bool):
    """(line, imported module, imported names) for every import in the file."""
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    package = module if is_pkg else module.rsplit(".", 1)[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield node.lineno, a.name, (), a.asname or a.name.split(".")[0]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            # our folder layout: nearfield.acquire etc. are mapped, so "acquire.x" is not ours
            yield node.lineno, target, tuple((a.name, a.asname or a.name) for a in node.names), None


def _violations(root: Path = ROOT):
    modules = {m for _, m, _ in _files(root)}

    def _resolve(target: str, name: str) -> str:
        """``from P import name``: the module ``P.name`` when it is one of ours, else ``P``."""
        return f"{target}.{name}" if f"{target}.{name}" in modules else target

    out = []
    for path, module, is_pkg in _files(root):
        me = _layer(module)
        rel = path.relative_to(root)
        aliases = {}
        for line, target, names, alias in _imports(path, module, is_pkg):
            targets = [_resolve(target, n) for n, _ in names] if names else [target]
            for t in targets:
                them = _layer(t)
                if them is None:
                    continue
                if me == "core" and them != "core":
                    out.append(f"{rel}:{line}: the core imports {t}")
                if me.startswith("stage") and them == "app":
                    out.append(f"{rel}:{line}: a stage imports the orchestration layer ({t})")
                if me.startswith("stage") and them == "facade":
                    out.append(f"{rel}:{line}: a stage imports the facade ({t})")
                if me == "facade" and (them == "app" or them in ("stage:acquire", "stage:process")):
                    out.append(f"{rel}:{line}: the facade imports {t}")
                if me in ("stage:process", "stage:render") and them == "stage:acquire":
                    out.append(f"{rel}:{line}: {me[6:]} imports acquire ({t})")
            for n, _ in names:
                if n.startswith("_") and not n.startswith("__") and _layer(target) is not None \
                        and target != module:
                    out.append(f"{rel}:{line}: imports the private name {n} from {target}")
            if alias and _layer(target) is not None:
                aliases[alias] = target
            for n, asname in names:
                t = _resolve(target, n)
                if t != target:          # `from P import module`: its attribute reads are checked too
                    aliases[asname] = t
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) \
                    and node.value.id in aliases and node.attr.startswith("_") \
                    and not node.attr.startswith("__") and aliases[node.value.id] != module:
                out.append(f"{rel}:{node.lineno}: reads the private {aliases[node.value.id]}.{node.attr}")
    return sorted(set(out))


def test_imports_follow_the_layers():
    bad = _violations()
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("source, expected", [
    ("from nearfield.render.emitter import register", "the core imports nearfield.render.emitter"),
    ("from .acquire.camera import CameraModel", "the core imports nearfield.acquire.camera"),
    ("from .app import cli", "the core imports nearfield.app"),
    ("from nearfield import mitsuba", "the core imports nearfield.mitsuba"),
    ("from .mitsuba import load_scene", "the core imports nearfield.mitsuba"),
    ("from .geometry import _private", "imports the private name _private"),
])
def test_the_scan_sees_function_level_and_relative_imports(tmp_path, source, expected):
    """The checker itself, on a small tree: an import hidden in a function of a core file."""
    for f in ("nearfield/__init__.py", "nearfield/geometry.py", "nearfield/mitsuba.py", "render/__init__.py",
              "render/emitter.py", "acquire/__init__.py", "acquire/camera.py", "app/__init__.py", "app/cli.py"):
        (tmp_path / f).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / f).write_text("")
    (tmp_path / "nearfield" / "probe.py").write_text(f"def f():\n    {source}\n")
    assert _violations(tmp_path) and any(expected in b for b in _violations(tmp_path)), _violations(tmp_path)
    (tmp_path / "nearfield" / "probe.py").write_text("from .geometry import Grid\n")
    assert _violations(tmp_path) == []


def test_a_stage_reading_another_files_private_attribute_is_found(tmp_path):
    for f in ("nearfield/__init__.py", "render/__init__.py", "acquire/__init__.py", "acquire/volpath.py"):
        (tmp_path / f).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / f).write_text("")
    (tmp_path / "render" / "x.py").write_text("from nearfield.acquire import volpath as V\nV._pass_seed(1)\n")
    bad = _violations(tmp_path)
    assert any("render imports acquire" in b for b in bad) and any("private nearfield.acquire.volpath._pass_seed" in b
                                                                     for b in bad), bad


@pytest.mark.parametrize("where, source, expected", [
    ("render/x.py", "from nearfield.mitsuba import load_scene", "a stage imports the facade (nearfield.mitsuba)"),
    ("render/x.py", "import nearfield.mitsuba", "a stage imports the facade (nearfield.mitsuba)"),
    ("nearfield/mitsuba.py", "from nearfield.acquire import camera", "the facade imports nearfield.acquire.camera"),
    ("nearfield/mitsuba.py", "from nearfield.app import cli", "the facade imports nearfield.app.cli"),
])
def test_the_facade_is_above_the_stages(tmp_path, where, source, expected):
    """nearfield.mitsuba may import the core and render; nothing below it imports it."""
    for f in ("nearfield/__init__.py", "nearfield/geometry.py", "nearfield/mitsuba.py", "render/__init__.py",
              "render/emitter.py", "acquire/__init__.py", "acquire/camera.py", "app/__init__.py", "app/cli.py"):
        (tmp_path / f).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / f).write_text("")
    (tmp_path / where).write_text(f"def f():\n    {source}\n")
    assert any(expected in b for b in _violations(tmp_path)), _violations(tmp_path)
    (tmp_path / "nearfield" / "mitsuba.py").write_text("from nearfield.render.emitter import emitter_dict\n"
                                                        "from nearfield.geometry import Grid\n")
    if where != "nearfield/mitsuba.py":
        (tmp_path / where).write_text("")
    assert _violations(tmp_path) == []
