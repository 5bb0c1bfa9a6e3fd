"""The package layout (docs/development.md, "Package map"): layers, no private imports across modules, small modules."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "plume_rl"

#: Lowest first: a package may import the packages of the layers below its own, never those above or beside it.
LAYERS: list[set[str]] = [
    {"files", "config", "registration", "progress"},
    {"physics", "transforms"},
    {"envs"},
    {"modules"},
    {"policies"},
    {"runs"},
    {"evaluation"},
    {"demos", "viz"},
    {"analysis"},
    {"training"},
    {"scaleout"},
    {"cli", "recipes"},
    {"__main__"},  # python -m plume_rl: the command, above everything
]
LAYER = {name: i for i, layer in enumerate(LAYERS) for name in layer}
MAX_LINES = 500


def _modules() -> list[Path]:
    return sorted(p for p in ROOT.rglob("*.py") if "__pycache__" not in p.parts)


def _unit(module: str) -> str:
    """``plume_rl.<unit>...``: the top-level package or module a dotted name lies in."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "plume_rl"


def _imports(path: Path) -> list[tuple[int, str, list[str]]]:
    """Every ``plume_rl`` import in ``path`` (lazy ones included): line, module, imported names."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "plume_rl":
            names = [a.name for a in node.names]
            if node.module == "plume_rl":
                out += [
                    (node.lineno, f"plume_rl.{n}", [])
                    for n in names
                    if (ROOT / n).exists() or (ROOT / f"{n}.py").exists()
                ]
            else:
                out.append((node.lineno, node.module, names))
        elif isinstance(node, ast.Import):
            out += [(node.lineno, a.name, []) for a in node.names if a.name.startswith("plume_rl.")]
    return out


def test_every_top_level_unit_has_a_layer():
    units = {
        p.stem if p.suffix == ".py" else p.name for p in ROOT.iterdir() if p.name not in ("__init__.py", "__pycache__")
    }
    units = {u for u in units if (ROOT / u).is_dir() and any((ROOT / u).glob("*.py")) or (ROOT / f"{u}.py").is_file()}
    assert units <= set(LAYER), f"place these in LAYERS (and in docs/development.md): {sorted(units - set(LAYER))}"


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_imports_go_down_the_layers_and_stay_public(path):
    rel = path.relative_to(ROOT)
    if rel.parts[0] == "__init__.py":
        return  # the root package re-exports the env API
    own = rel.parts[0].removesuffix(".py")
    bad = []
    for line, module, names in _imports(path):
        unit = _unit(module)
        if unit == own or unit == "plume_rl":
            if unit == "plume_rl" and own in LAYER and LAYER[own] < LAYER["envs"]:
                bad.append(f"line {line}: {module} (the root package sits on envs)")
            continue
        if unit not in LAYER or LAYER[unit] >= LAYER[own]:
            bad.append(f"line {line}: {own} imports {module}")
        private = [n for n in names if n.startswith("_")]
        if private:
            bad.append(f"line {line}: private {private} from {module}")
    assert not bad, f"{rel}: " + "; ".join(bad)


def test_no_module_is_over_the_limit():
    long = {
        str(p.relative_to(ROOT)): n
        for p in _modules()
        if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_LINES
    }
    assert not long, f"modules over {MAX_LINES} lines (split them by job): {long}"
