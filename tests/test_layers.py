"""Dependencies point one way: neuromech <- envs <- optim <- experiments (ARCHITECTURE.md). No module
imports from a layer after its own, at module level or inside a function."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("neuromech", "envs", "optim", "experiments")


def _imported_packages(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module.split(".")[0])
    return out


@pytest.mark.parametrize("layer", LAYERS)
def test_no_module_imports_from_a_later_layer(layer):
    later = set(LAYERS[LAYERS.index(layer) + 1:])
    bad = {str(p.relative_to(ROOT)): sorted(_imported_packages(p) & later)
           for p in sorted((ROOT / layer).rglob("*.py"))}
    assert not {k: v for k, v in bad.items() if v}, f"{layer} imports from later layers: {bad}"


def test_the_check_sees_a_backward_import(tmp_path):
    p = tmp_path / "m.py"
    p.write_text("def f():\n    from experiments import runner\n    return runner\n")
    assert "experiments" in _imported_packages(p)
