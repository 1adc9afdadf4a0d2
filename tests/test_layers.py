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


# ---------------------------------------------------------------- rooms and facades
# experiments/ is made of rooms: each sub-package (configs, store, runs, figures, robustness, beyond, paper) and
# each top-level module (cli, api) is one (docs/layout.md). Rooms import one way (no cycle between two rooms,
# even through a function-level import), and no module hands on names it imported: a name is taken from the
# module that defines it, so no facade stands between a caller and the code.
PACKAGES = ("neuromech", "envs", "optim", "experiments")


def _module_name(path: Path, root: Path = ROOT) -> str:
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules(root: Path = ROOT) -> dict[str, Path]:
    return {_module_name(p, root): p for pkg in PACKAGES for p in sorted((root / pkg).rglob("*.py"))}


def _project_imports(path: Path) -> list[tuple[str, str | None, int]]:
    """(module, name or None, line) of every import of a project module in `path`, module or function level."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            out += [(a.name, None, node.lineno) for a in node.names if a.name.split(".")[0] in PACKAGES]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module \
                and node.module.split(".")[0] in PACKAGES:
            out += [(node.module, a.name, node.lineno) for a in node.names]
    return out


def _room(module: str) -> str:
    """experiments.store.results -> experiments.store; experiments.cli -> experiments.cli."""
    return ".".join(module.split(".")[:2])


def room_cycles(root: Path = ROOT) -> list[str]:
    """Each pair of experiments/ rooms that import each other, with one import line of each way."""
    mods = _modules(root)
    seen: dict[tuple[str, str], str] = {}
    for mod, path in mods.items():
        if not mod.startswith("experiments."):
            continue
        for target, name, line in _project_imports(path):
            full = f"{target}.{name}" if name and f"{target}.{name}" in mods else target
            if full.startswith("experiments.") and _room(full) != _room(mod):
                seen.setdefault((_room(mod), _room(full)), f"{path.relative_to(root)}:{line}")
    return sorted(f"{a} <-> {b}: {seen[a, b]} and {seen[b, a]}" for a, b in seen if (b, a) in seen and a < b)


def _own_and_imported(path: Path) -> tuple[set[str], set[str]]:
    """The names a module defines at its top level (def, class, assignment), and those it only imports there."""
    own, imported = set(), set()
    tree = ast.parse(path.read_text(), filename=str(path))
    for stmt in tree.body:
        for node in ast.walk(stmt) if isinstance(stmt, (ast.If, ast.Try, ast.With)) else [stmt]:
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                own.add(node.name)
            elif isinstance(node, (ast.Assign, ast.AnnAssign, ast.AugAssign)):
                for t in node.targets if isinstance(node, ast.Assign) else [node.target]:
                    own |= {n.id for n in ast.walk(t) if isinstance(n, ast.Name)}
            elif isinstance(node, (ast.Import, ast.ImportFrom)):
                imported |= {(a.asname or a.name).split(".")[0] for a in node.names}
    return own, imported - own


def _bound_modules(tree: ast.AST, mods: dict) -> dict[str, str]:
    """Local name -> the project module it stands for (`from pkg import mod [as m]`, `import pkg.mod as m`)."""
    bound = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            for a in node.names:
                if f"{node.module}.{a.name}" in mods:
                    bound[a.asname or a.name] = f"{node.module}.{a.name}"
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.asname and a.name in mods:
                    bound[a.asname] = a.name
    return bound


def handed_on(root: Path = ROOT) -> list[str]:
    """Every use, anywhere in the repository, of a name that a project module only imports (a re-export):
    `from M import n` or `m.n` with `m` bound to M, where M did not define n. Also every project module that
    imports names of other project modules and defines none of its own (a facade)."""
    mods = _modules(root)
    names = {m: _own_and_imported(p) for m, p in mods.items()}
    bad = []
    for mod, path in mods.items():
        own, _ = names[mod]
        if not own and any(name and f"{target}.{name}" not in mods for target, name, _ in _project_imports(path)):
            bad.append(f"{path.relative_to(root)}: a facade (imports project names, defines none)")
    users = [p for d in (*PACKAGES, "tests", "benchmarks") for p in sorted((root / d).rglob("*.py"))]
    for path in users:
        tree = ast.parse(path.read_text(), filename=str(path))
        for target, name, line in _project_imports(path):
            if name is None:
                continue
            if f"{target}.{name}" in mods:
                continue
            if target in mods and name not in names[target][0] and name in names[target][1]:
                bad.append(f"{path.relative_to(root)}:{line}: from {target} import {name} (imported there, not defined)")
        bound = _bound_modules(tree, mods)
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in bound:
                m = bound[node.value.id]
                own, imported = names[m]
                if node.attr not in own and node.attr in imported and f"{m}.{node.attr}" not in mods:
                    bad.append(f"{path.relative_to(root)}:{node.lineno}: {node.value.id}.{node.attr} "
                               f"({m} imports it, does not define it)")
    return bad


def test_rooms_of_experiments_import_one_way():
    assert room_cycles() == []


def test_no_module_hands_on_names_it_imported():
    assert handed_on() == []


def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    for pkg in PACKAGES:
        (tmp_path / pkg).mkdir(exist_ok=True)
    return tmp_path


def test_the_checks_see_a_room_cycle_and_a_facade(tmp_path):
    root = _tree(tmp_path, {
        "experiments/__init__.py": "", "experiments/cli.py": "from experiments.paper import stages\n",
        "experiments/paper/__init__.py": "",
        "experiments/paper/stages.py": "def run():\n    from experiments import cli\n    return cli\n",
        "experiments/store/__init__.py": "", "experiments/store/results.py": "def read():\n    return 1\n",
        "experiments/store/old.py": "from experiments.store.results import read  # noqa: F401\n",
        "experiments/runs/__init__.py": "",
        "experiments/runs/run.py": "from experiments.store import old\nfrom experiments.store.old import read\n"
                                   "X = old.read() + read()\n"})
    assert room_cycles(root) == ["experiments.cli <-> experiments.paper: experiments/cli.py:1 and "
                                 "experiments/paper/stages.py:2"]
    assert handed_on(root) == [
        "experiments/store/old.py: a facade (imports project names, defines none)",
        "experiments/runs/run.py:2: from experiments.store.old import read (imported there, not defined)",
        "experiments/runs/run.py:3: old.read (experiments.store.old imports it, does not define it)"]


def private_imports(root: Path = ROOT) -> list[str]:
    """Every `from M import _name`, and every `m._name` with m bound to M, where M or the user is under
    experiments/: a name shared between two modules is public (tests import what they check through the
    public names too)."""
    mods = _modules(root)
    bad = []
    for d in (*PACKAGES, "tests", "benchmarks"):
        for path in sorted((root / d).rglob("*.py")):
            rel = path.relative_to(root)
            for target, name, line in _project_imports(path):
                if name and name.startswith("_") and target in mods and f"{target}.{name}" not in mods \
                        and "experiments" in (target.split(".")[0], rel.parts[0]):
                    bad.append(f"{rel}:{line}: from {target} import {name}")
            tree = ast.parse(path.read_text(), filename=str(path))
            bound = _bound_modules(tree, mods)
            for node in ast.walk(tree):
                if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) \
                        and node.value.id in bound and node.attr.startswith("_") and not node.attr.startswith("__"):
                    m = bound[node.value.id]
                    if "experiments" in (m.split(".")[0], rel.parts[0]):
                        bad.append(f"{rel}:{node.lineno}: {node.value.id}.{node.attr}")
    return bad


def test_no_private_name_crosses_a_module_of_experiments(tmp_path):
    assert private_imports() == []
    root = _tree(tmp_path, {"experiments/__init__.py": "", "experiments/a.py": "def _f():\n    return 1\n",
                            "experiments/b.py": "from experiments.a import _f\n",
                            "experiments/c.py": "from experiments import a\nX = a._f()\n"})
    assert private_imports(root) == ["experiments/b.py:1: from experiments.a import _f", "experiments/c.py:2: a._f"]
