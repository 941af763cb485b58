"""Import directions of the code base, read from the source with ``ast`` (nothing is imported).

* ``cgpdm`` is a one-way stack (:data:`CGPDM_LAYERS`): a module imports only modules of its own
  or lower layers, every import is at module level (no function-level or ``TYPE_CHECKING``
  imports), and ``cgpdm`` imports neither ``cloth_gym`` nor ``agents``;
* ``cloth_gym/sim`` imports no ``gymnasium`` (directly, or through another ``cloth_gym`` module
  than ``cloth_gym.sim`` and ``cloth_gym.utils``);
* ``scripts`` import no ``tests``;
* the paper-protocol modules are imported only by each other, ``scripts/reproduce_paper.py``,
  their tests and the known importers of :data:`PAPER_IMPORTERS_TO_MOVE`.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: cgpdm's layers, bottom first: a module may import modules of its own layer or lower ones.
CGPDM_LAYERS: tuple[frozenset[str], ...] = (
    frozenset({"_version", "linalg", "kernels", "pca", "metrics", "serialization", "benchmarks", "protocol"}),
    frozenset({"validation"}),  # argument checks
    frozenset({"data"}),  # TrainingData, array checks
    frozenset({"parameters"}),  # GPDMParameters
    frozenset({"objective", "posterior"}),  # L_y, L_x; the predictive cache
    frozenset({"fitting", "inference", "rollout"}),  # optimiser, encode, predict/rollout
    frozenset({"persistence"}),  # file helpers, class registry
    frozenset({"model", "baselines"}),  # CGPDM, PCALinear
    frozenset({"__init__"}),  # the package's public names
)

PAPER_MODULES = frozenset({"agents.experiments", "agents.experiment_report", "agents.stats"})
PAPER_FILES = frozenset({"agents/experiments.py", "agents/experiment_report.py", "agents/stats.py",
                         "scripts/reproduce_paper.py"})
#: Importers of the paper-protocol modules outside PAPER_FILES today; the agents restructuring
#: (issue 16) moves the protocol into its own subpackage and removes these.
PAPER_IMPORTERS_TO_MOVE = frozenset({"agents/__init__.py", "agents/evaluation.py", "scripts/bench_mpc.py"})


@dataclass(frozen=True)
class Import:
    module: str  # resolved dotted name (a submodule when ``from pkg import submodule``)
    line: int
    top_level: bool  # a statement of the module body (not in a function, class or ``if``)
    type_checking: bool  # under ``if TYPE_CHECKING:``


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _is_module(dotted: str) -> bool:
    base = ROOT.joinpath(*dotted.split("."))
    return base.with_suffix(".py").is_file() or (base / "__init__.py").is_file()


def _resolve(node: ast.ImportFrom, path: Path) -> str:
    if not node.level:
        return node.module or ""
    package = _module_name(path).split(".")
    if path.name != "__init__.py":
        package = package[:-1]
    package = package[: len(package) - node.level + 1]
    return ".".join(package + ([node.module] if node.module else []))


def imports_of(path: Path) -> list[Import]:
    """Every import statement of ``path``, resolved to module names."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    top = {id(node) for node in tree.body}
    guarded = {id(inner) for node in ast.walk(tree) if isinstance(node, ast.If) and _is_type_checking(node.test)
               for inner in ast.walk(node)}
    found: list[Import] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = _resolve(node, path)
            names = [f"{base}.{a.name}" if _is_module(f"{base}.{a.name}") else base for a in node.names]
        else:
            continue
        found += [Import(name, node.lineno, id(node) in top, id(node) in guarded) for name in names]
    return found


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _files(folder: str) -> list[Path]:
    return sorted((ROOT / folder).rglob("*.py"))


def _rel(path: Path) -> str:
    return path.relative_to(ROOT).as_posix()


def _layer(module: str) -> int:
    for i, layer in enumerate(CGPDM_LAYERS):
        if module in layer:
            return i
    raise AssertionError(f"cgpdm.{module} is in no layer of CGPDM_LAYERS: place it there")


def test_every_cgpdm_module_has_a_layer() -> None:
    modules = {p.stem for p in (ROOT / "cgpdm").glob("*.py")}
    listed = set().union(*CGPDM_LAYERS)
    assert modules == listed, f"unlisted: {sorted(modules - listed)}, missing: {sorted(listed - modules)}"


@pytest.mark.parametrize("path", _files("cgpdm"), ids=_rel)
def test_cgpdm_imports_only_its_own_or_lower_layers(path: Path) -> None:
    own = _layer(path.stem)
    for imp in imports_of(path):
        if imp.module == "cgpdm" or imp.module.startswith("cgpdm."):
            target = "__init__" if imp.module == "cgpdm" else imp.module.split(".")[1]
            assert _layer(target) <= own, (f"{_rel(path)}:{imp.line} (layer {own}) imports {imp.module} "
                                           f"(layer {_layer(target)})")


@pytest.mark.parametrize("path", _files("cgpdm"), ids=_rel)
def test_cgpdm_imports_at_module_level_only_and_no_applications(path: Path) -> None:
    for imp in imports_of(path):
        where = f"{_rel(path)}:{imp.line} imports {imp.module}"
        assert imp.top_level and not imp.type_checking, f"{where} inside a function, class or TYPE_CHECKING block"
        root = imp.module.split(".")[0]
        assert root not in {"cloth_gym", "agents", "tests", "scripts"}, where


@pytest.mark.parametrize("path", _files("cloth_gym/sim"), ids=_rel)
def test_cloth_gym_sim_imports_no_gymnasium(path: Path) -> None:
    for imp in imports_of(path):
        where = f"{_rel(path)}:{imp.line} imports {imp.module}"
        assert imp.module.split(".")[0] != "gymnasium", where
        if imp.module.startswith("cloth_gym"):
            assert imp.module.startswith("cloth_gym.sim") or imp.module == "cloth_gym.utils", where
    utils = [imp.module for imp in imports_of(ROOT / "cloth_gym" / "utils.py")]
    assert not [m for m in utils if m.split(".")[0] == "gymnasium" or m.startswith("cloth_gym.envs")]


@pytest.mark.parametrize("path", _files("scripts"), ids=_rel)
def test_scripts_import_no_tests(path: Path) -> None:
    for imp in imports_of(path):
        assert imp.module.split(".")[0] != "tests", f"{_rel(path)}:{imp.line} imports {imp.module}"


def test_paper_protocol_modules_are_imported_only_by_the_protocol() -> None:
    allowed = PAPER_FILES | PAPER_IMPORTERS_TO_MOVE
    importers = {}
    for folder in ("agents", "cgpdm", "cloth_gym", "scripts"):
        for path in _files(folder):
            hits = [imp.module for imp in imports_of(path) if imp.module in PAPER_MODULES]
            if hits:
                importers[_rel(path)] = hits
    assert set(importers) <= allowed, {k: v for k, v in importers.items() if k not in allowed}


def test_the_import_parser_resolves_submodules_and_guards() -> None:
    found = {imp.module: imp for imp in imports_of(ROOT / "tests" / "test_architecture.py")}
    assert "ast" in found and found["ast"].top_level
    model = {imp.module for imp in imports_of(ROOT / "cgpdm" / "model.py")}
    assert "cgpdm.inference" in model and "cgpdm.parameters" in model
