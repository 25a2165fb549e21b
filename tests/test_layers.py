"""The house in layers: every import (absolute, relative, `from package import module`, at the
top of a file or inside a function) runs down the layers, never up; modules stay small; the
packages' top levels stay short. The checker is tried on a planted upward import first, so a
checker that could not fail would fail here."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("marxbot_mj", "training", "marxbot_cli")
# Bottom to top; a module may import its own layer and those before it. Peers share a rank.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("marxbot_mj", "marxbot_mj.resources", "marxbot_mj.fields", "marxbot_mj.registry"),  # leaves
    ("marxbot_mj.world",),
    ("marxbot_mj.expert",),
    ("marxbot_mj.episode",),
    ("marxbot_mj.data",),
    ("marxbot_mj.runner",),
    ("marxbot_mj.metrics",),
    ("marxbot_mj.gym", "marxbot_mj.plots", "marxbot_mj.recording"),
    ("marxbot_mj.bench",),
    ("training",),
    ("training.net",),
    ("training.fit",),
    ("training.stages",),
    ("training.studies",),
    ("marxbot_cli",),
    ("tools",),
)
MAX_LINES = 420
MAX_TOP_LEVEL = {"marxbot_mj": 6, "training": 8}


def module_name(path: Path, root: Path = ROOT) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def layer_of(module: str) -> int:
    """The rank of the longest layer prefix that names `module` (or a package above it)."""
    best, rank = -1, None
    for i, layer in enumerate(LAYERS):
        for prefix in layer:
            if (module == prefix or module.startswith(prefix + ".")) and len(prefix) > best:
                best, rank = len(prefix), i
    if rank is None:
        raise AssertionError(f"{module} is in no layer: add its folder to LAYERS")
    return rank


def imported_modules(path: Path, root: Path = ROOT) -> set[str]:
    """Project modules `path` imports, resolved: `from a import b` names `a.b` where b is a
    module of its own, else `a`."""
    here = module_name(path, root)
    package = here if path.name == "__init__.py" else here.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            for alias in node.names:
                candidate = f"{source}.{alias.name}"
                as_file = root.joinpath(*candidate.split("."))
                is_module = (
                    as_file.with_suffix(".py").exists() or (as_file / "__init__.py").exists()
                )
                found.add(candidate if is_module else source)
    return {m for m in found if m.split(".")[0] in (*PACKAGES, "tools")}


def upward_imports(root: Path = ROOT) -> list[str]:
    found = []
    for path in sorted(_sources(root)):
        here = module_name(path, root)
        for target in sorted(imported_modules(path, root)):
            if layer_of(target) > layer_of(here):
                found.append(f"{here} imports {target}, a layer above it")
    return found


def _sources(root: Path) -> list[Path]:
    return [p for top in (*PACKAGES, "tools") for p in (root / top).rglob("*.py")]


def test_the_checker_finds_a_planted_upward_import(tmp_path):
    for module, text in {
        "marxbot_mj/__init__.py": "",
        "marxbot_mj/world/__init__.py": "",
        "marxbot_mj/world/scanner.py": "from ..runner import batch\n",
        "marxbot_mj/runner/__init__.py": "",
        "marxbot_mj/runner/batch.py": "from marxbot_mj.world import scanner\n",
        "marxbot_mj/expert/__init__.py": "def f():\n    from marxbot_mj import episode\n",
        "marxbot_mj/episode/__init__.py": "",
        "training/__init__.py": "",
        "marxbot_cli/__init__.py": "",
        "tools/__init__.py": "",
    }.items():
        (tmp_path / module).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / module).write_text(text)
    assert upward_imports(tmp_path) == [
        "marxbot_mj.expert imports marxbot_mj.episode, a layer above it",
        "marxbot_mj.world.scanner imports marxbot_mj.runner.batch, a layer above it",
    ]


def test_no_import_runs_up_a_layer():
    assert upward_imports() == []


def test_the_packages_never_import_the_tools_or_torch_below_training():
    for path in _sources(ROOT):
        here = module_name(path)
        if here.startswith("tools"):
            continue
        imports = imported_modules(path)
        assert not any(m.startswith("tools") for m in imports), here
        if here.startswith("marxbot_mj"):
            tree = ast.parse(path.read_text())
            names = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
            names |= {n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
            assert not any(n.split(".")[0] in ("torch", "training") for n in names), here


@pytest.mark.parametrize("package", sorted(MAX_TOP_LEVEL))
def test_top_levels_stay_short(package):
    modules = sorted(p.name for p in (ROOT / package).glob("*.py"))
    assert len(modules) <= MAX_TOP_LEVEL[package], modules


def test_modules_stay_small():
    long = {
        module_name(p): n
        for p in _sources(ROOT)
        if (n := len(p.read_text().splitlines())) > MAX_LINES
    }
    assert long == {}, f"modules over {MAX_LINES} lines: split them by what they hold"
