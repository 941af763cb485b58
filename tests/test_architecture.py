"""Import directions of the code base, read from the source with ``ast`` (nothing is imported).

* ``cgpdm`` is a one-way stack (:data:`CGPDM_LAYERS`): a module imports only modules of its own
  or lower layers, every import is at module level (no function-level or ``TYPE_CHECKING``
  imports), and ``cgpdm`` imports neither ``cloth_gym`` nor ``agents``;
* ``cloth_gym/sim`` imports no ``gymnasium`` (directly, or through another ``cloth_gym`` module
  than ``cloth_gym.sim`` and ``cloth_gym.utils``);
* ``agents`` is six subpackages (:data:`AGENTS_ALLOWED`): ``common`` (shared facts such as the
  seeding scheme) imports no other one and every other may import it; ``model`` imports no other
  one but ``common``, ``control`` may import ``model``, ``loop`` ``control`` and ``model``, ``paper``
  all of them but ``studies``, ``studies`` all of them; so nothing in ``agents`` outside ``paper`` and
  ``studies`` imports ``paper``, and nothing imports ``studies``. Function-level imports count too. From
  the package root a subpackage imports only its lazy-export helper, and the name maps
  (``_EXPORTS``) of the root and the subpackages point at modules that exist (a subpackage's into
  itself), agreeing with each other;
* ``agents`` imports no ``scripts`` or ``tests``, ``scripts`` import no ``tests``, ``cloth_gym`` imports
  no ``agents`` (its gym entry point of the surrogate is a string);
* scripts are argparse shims: no function of ``scripts/`` but ``main`` takes an ``argparse.Namespace``
  (a parameter annotated ``Namespace`` or named ``args``); the others take the values they use.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: cgpdm's layers, bottom first: a module may import modules of its own layer or lower ones.
CGPDM_LAYERS: tuple[frozenset[str], ...] = (
    frozenset({"_version", "linalg", "kernels", "pca", "metrics", "serialization", "benchmarks", "protocol",
               "presets"}),
    frozenset({"validation"}),  # argument checks
    frozenset({"data"}),  # TrainingData, array checks
    frozenset({"parameters"}),  # GPDMParameters
    frozenset({"objective", "posterior", "variational"}),  # L_y, L_x; the predictive cache; sparse bound
    frozenset({"fitting", "inference", "rollout"}),  # optimiser, encode, predict/rollout
    frozenset({"persistence"}),  # file helpers, class registry
    frozenset({"model", "baselines", "sparse"}),  # CGPDM, PCALinear, SparseCGPDM
    frozenset({"__init__"}),  # the package's public names
)

#: The agents subpackages and the other agents subpackages each may import.
AGENTS_ALLOWED: dict[str, frozenset[str]] = {
    "common": frozenset(),
    "model": frozenset({"common"}),
    "control": frozenset({"common", "model"}),
    "loop": frozenset({"common", "control", "model"}),
    "paper": frozenset({"common", "model", "control", "loop"}),
    "studies": frozenset({"common", "model", "control", "loop", "paper"}),
}
#: What a module of agents may import from the package root ``agents`` itself.
AGENTS_ROOT_NAMES = frozenset({"_lazy_exports"})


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


def _names_namespace(annotation: ast.expr | None) -> bool:
    """Whether an annotation names ``Namespace`` (``argparse.Namespace``, ``Namespace``, ``"argparse.Namespace"``,
    ``Namespace | None``, ...)."""
    if annotation is None:
        return False
    for node in ast.walk(annotation):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            try:
                if _names_namespace(ast.parse(node.value, mode="eval").body):
                    return True
            except SyntaxError:
                continue
        elif (isinstance(node, ast.Name) and node.id == "Namespace") or (
                isinstance(node, ast.Attribute) and node.attr == "Namespace"):
            return True
    return False


def namespace_parameters(path: Path) -> list[str]:
    """``"line: function(parameter)"`` for each parameter of a function (or lambda) of ``path``, other than
    ``main``, that is annotated with ``Namespace`` or named ``args``."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.name != "main":
            name = node.name
        elif isinstance(node, ast.Lambda):
            name = "lambda"
        else:
            continue
        arguments = node.args
        parameters = [*arguments.posonlyargs, *arguments.args, *arguments.kwonlyargs,
                      *(a for a in (arguments.vararg, arguments.kwarg) if a is not None)]
        found += [(node.lineno, f"{name}({a.arg})") for a in parameters
                  if a.arg == "args" or _names_namespace(a.annotation)]
    return [f"{line}: {what}" for line, what in sorted(found)]


@pytest.mark.parametrize("path", _files("scripts"), ids=_rel)
def test_scripts_pass_no_namespace_beyond_main(path: Path) -> None:
    found = namespace_parameters(path)
    assert not found, (f"{_rel(path)}: {', '.join(found)} take the parsed flags; pass the values they use "
                       "(or a config) from main instead")


def test_the_namespace_finder_sees_annotations_and_names(tmp_path: Path) -> None:
    source = tmp_path / "script.py"
    source.write_text("import argparse\nfrom argparse import Namespace\n"
                      "def main(args: argparse.Namespace) -> None: ...\n"
                      "def a(ns: argparse.Namespace) -> None: ...\n"
                      "def b(x: int, *, ns: 'Namespace | None' = None) -> None: ...\n"
                      "def c(args) -> None: ...\n"
                      "def parse_args(argv: list[str] | None = None) -> argparse.Namespace: ...\n"
                      "f = lambda args: args\n", encoding="utf-8")
    assert namespace_parameters(source) == ["4: a(ns)", "5: b(ns)", "6: c(args)", "8: lambda(args)"]


def _subpackage(module: str) -> str | None:
    """``"control"`` for ``agents.control.mpc``; None for the root ``agents`` or outside agents."""
    parts = module.split(".")
    return parts[1] if parts[0] == "agents" and len(parts) > 1 else None


def test_agents_modules_live_in_the_subpackages() -> None:
    assert {p.name for p in (ROOT / "agents").glob("*.py")} == {"__init__.py"}
    subpackages = {p.name for p in (ROOT / "agents").iterdir() if p.is_dir() and p.name != "__pycache__"}
    assert subpackages == set(AGENTS_ALLOWED)
    for name in AGENTS_ALLOWED:
        assert (ROOT / "agents" / name / "__init__.py").is_file(), name


@pytest.mark.parametrize("path", _files("agents"), ids=_rel)
def test_agents_subpackages_import_only_those_below(path: Path) -> None:
    own = _subpackage(_module_name(path))
    for imp in imports_of(path):
        where = f"{_rel(path)}:{imp.line} imports {imp.module}"
        assert imp.module.split(".")[0] not in {"scripts", "tests"}, where
        target = _subpackage(imp.module)
        if imp.module.split(".")[0] != "agents" or target is None or own is None:
            continue
        assert target == own or target in AGENTS_ALLOWED[own], where


@pytest.mark.parametrize("path", _files("agents"), ids=_rel)
def test_agents_import_from_the_package_root_only_its_helper(path: Path) -> None:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            assert "agents" not in {a.name for a in node.names}, f"{_rel(path)}:{node.lineno} imports agents"
        elif isinstance(node, ast.ImportFrom) and _resolve(node, path) == "agents":
            names = {a.name for a in node.names}
            assert names <= AGENTS_ROOT_NAMES, f"{_rel(path)}:{node.lineno} imports {sorted(names)} from agents"


def _exports(path: Path) -> dict[str, str]:
    """The ``_EXPORTS`` literal (name -> module) of a package ``__init__``."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "_EXPORTS" for t in node.targets):
            return ast.literal_eval(node.value)
    raise AssertionError(f"{_rel(path)} has no _EXPORTS")


def test_agents_export_maps_point_at_existing_modules_and_agree() -> None:
    root = _exports(ROOT / "agents" / "__init__.py")
    maps = {name: _exports(ROOT / "agents" / name / "__init__.py") for name in AGENTS_ALLOWED}
    for package, exports in [("agents", root)] + [(f"agents.{n}", m) for n, m in maps.items()]:
        for name, module in exports.items():
            assert _is_module(module) and _subpackage(module) is not None, f"{package}: {name} -> {module}"
            if package != "agents":
                assert _subpackage(module) == package.split(".")[1], f"{package}: {name} -> {module}"
    for name, module in root.items():
        assert maps[_subpackage(module)].get(name) == module, f"agents.{name} -> {module} is not exported there"


@pytest.mark.parametrize("path", _files("cloth_gym"), ids=_rel)
def test_cloth_gym_imports_no_agents(path: Path) -> None:
    for imp in imports_of(path):
        assert imp.module.split(".")[0] not in {"agents", "scripts", "tests"}, f"{_rel(path)}:{imp.line} imports {imp.module}"


@pytest.mark.parametrize("path", _files("cloth_gym"), ids=_rel)
def test_cloth_gym_names_no_agents_module_even_as_a_string(path: Path) -> None:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    named = [node.value for node in ast.walk(tree) if isinstance(node, ast.Constant)
             and isinstance(node.value, str) and node.value.startswith("agents.")]
    assert not named, f"{_rel(path)} names {named}: agents registers its own envs"


def test_agents_registers_the_surrogate_id_at_an_existing_class() -> None:
    import subprocess
    import sys

    code = ("import gymnasium as gym, cloth_gym; before = 'cloth_gym/CGPDMSurrogate-v0' in gym.registry; "
            "import agents; spec = gym.spec('cloth_gym/CGPDMSurrogate-v0'); "
            "print(before, spec.entry_point, spec.max_episode_steps)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out[0] == "False" and out[2] == "None", out
    module, _, name = out[1].partition(":")
    assert _is_module(module) and _subpackage(module) in AGENTS_ALLOWED, out[1]
    assert f"class {name}(" in ROOT.joinpath(*module.split(".")).with_suffix(".py").read_text(encoding="utf-8")


def test_the_import_parser_resolves_submodules_and_guards() -> None:
    found = {imp.module: imp for imp in imports_of(ROOT / "tests" / "test_architecture.py")}
    assert "ast" in found and found["ast"].top_level
    model = {imp.module for imp in imports_of(ROOT / "cgpdm" / "model.py")}
    assert "cgpdm.inference" in model and "cgpdm.parameters" in model
