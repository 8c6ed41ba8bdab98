"""The codebase's layering and documentation rules, checked on the source (AST) of every module.

Layers: the core (twin/{errors,hashing,config,argtypes}.py) imports nothing of the project's layers;
``twin.physics`` imports only the core, numpy, scipy and numba; ``twin.monitor`` (condition indicators
and diagnosis) only the core, physics, numpy and scipy; ``twin.learn`` may import physics and
monitor; only the figure modules (``twin/learn/report.py``, ``twin/monitor/figures.py``) import
matplotlib; ``twin.service`` may import physics and monitor and loads ``twin.learn`` only inside a
function (the inference node's start-up); ``twin.cli`` imports the layers only inside functions (so
``twin --help`` stays fast), except their declarative modules of constants and typed configuration;
the library never imports a node package (sim_node, infer_node, viz, monitor_node); nobody imports a
private module.
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LIBRARY = ROOT / "twin"
NODE_PACKAGES = ("sim_node", "infer_node", "viz", "monitor_node")
CORE = {"twin", "twin.errors", "twin.hashing", "twin.config", "twin.argtypes"}
#: third-party packages each layer may import anywhere in its modules
ALLOWED_THIRD_PARTY = {
    "core": {"numpy"},
    "physics": {"numpy", "scipy", "numba", "llvmlite"},
    "monitor": {"numpy", "scipy"},
    "learn": {"numpy", "scipy", "torch", "safetensors", "tqdm", "numba", "llvmlite"},
    "service": {"numpy", "zenoh", "orjson", "simdjson"},
    "cli": {"tqdm"},
}
#: light modules of other layers the CLI may import at module level (constants and typed configuration)
CLI_MODULE_LEVEL = {"twin.physics.paper", "twin.physics.profiles", "twin.physics.sensors",
                    "twin.learn.config", "twin.service.defaults",
                    "twin.service.node_cli"}
STDLIB = set(sys.stdlib_module_names)
#: the only modules that draw (so training, metrics and diagnosis never load matplotlib)
FIGURE_MODULES = {"twin.learn.report", "twin.monitor.figures"}


def modules(base: Path) -> list[Path]:
    """Every .py file under ``base``."""
    return sorted(p for p in base.rglob("*.py") if "__pycache__" not in p.parts)


def module_name(path: Path) -> str:
    """Dotted module name of a source file of the repository."""
    rel = path.relative_to(ROOT).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def layer(name: str) -> str:
    """The layer of a twin module: core, physics, monitor, learn, service or cli."""
    parts = name.split(".")
    if len(parts) > 1 and parts[1] in ("physics", "monitor", "learn", "service", "cli"):
        return parts[1]
    return "core"


def imports(path: Path) -> list[tuple[str, bool]]:
    """(imported module, imported at module level?) for every import statement of a file."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    top = {id(n) for n in tree.body}
    # imports under `if TYPE_CHECKING:` or try/except at module level still count as module level
    for n in tree.body:
        if isinstance(n, ast.If | ast.Try):
            top |= {id(c) for c in ast.walk(n)}
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, id(node) in top) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [f"{node.module}.{a.name}" for a in node.names]
            # `from twin.service import wire` imports the module twin.service.wire
            out += [(n if n.startswith("twin.") and _is_module(n) else node.module, id(node) in top) for n in names]
    return out


def _is_module(dotted: str) -> bool:
    p = ROOT.joinpath(*dotted.split("."))
    return p.with_suffix(".py").exists() or (p / "__init__.py").exists()


def library_files() -> list[Path]:
    """Every module of the twin library."""
    return modules(LIBRARY)


@pytest.mark.parametrize("path", library_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_layer_rules(path: Path) -> None:
    """Each library module imports only what its layer may."""
    me = module_name(path)
    mine = layer(me)
    bad = []
    for mod, top_level in imports(path):
        root = mod.split(".")[0]
        if root in NODE_PACKAGES:
            bad.append(f"{mod}: the library never imports a node package")
        elif any(part.startswith("_") and not part.startswith("__") for part in mod.split(".")[1:]):
            bad.append(f"{mod}: private module")
        elif root == "twin":
            theirs = layer(mod) if mod not in CORE else "core"
            if mod in CORE or theirs == mine:
                continue
            if mine == "core":
                bad.append(f"{mod}: the core imports no layer")
            elif mine == "physics":
                bad.append(f"{mod}: physics imports only the core")
            elif mine == "monitor" and theirs != "physics":
                bad.append(f"{mod}: monitor may import physics only")
            elif mine == "learn" and theirs not in ("physics", "monitor"):
                bad.append(f"{mod}: learn may import physics and monitor only")
            elif mine == "service" and theirs == "learn" and top_level:
                bad.append(f"{mod}: service loads learn only inside the inference node's start-up")
            elif mine == "service" and theirs not in ("physics", "learn", "monitor"):
                bad.append(f"{mod}: service may import physics only")
            elif mine == "cli" and top_level and mod not in CLI_MODULE_LEVEL:
                bad.append(f"{mod}: the CLI imports the layers inside its commands' run functions")
        elif root == "matplotlib":
            if me not in FIGURE_MODULES:
                bad.append(f"{mod}: only the figure modules {sorted(FIGURE_MODULES)} import matplotlib")
        elif root not in STDLIB and root != "__future__":
            allowed = ALLOWED_THIRD_PARTY[mine]
            if mine == "cli" and not top_level:
                continue  # a command may import whatever its run function drives
            if root not in allowed:
                bad.append(f"{mod}: third-party package not allowed in the {mine} layer")
    assert not bad, f"{me}: " + "; ".join(bad)


@pytest.mark.parametrize("package", NODE_PACKAGES)
def test_node_packages_are_thin(package: str) -> None:
    """Node processes use the public library only (no private modules, no other node package)."""
    for path in modules(ROOT / package):
        for mod, _ in imports(path):
            parts = mod.split(".")
            assert not any(p.startswith("_") and not p.startswith("__") for p in parts[1:]), (path, mod)
            assert parts[0] not in set(NODE_PACKAGES) - {package}, (path, mod)


def test_cli_import_is_light() -> None:
    """``import twin.cli`` (and building its parser) loads no torch, matplotlib, numba or scipy.optimize."""
    code = "import sys, twin.cli; twin.cli.build_parser(); print(' '.join(sorted(sys.modules)))"
    loaded = set(subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True,
                                cwd=ROOT).stdout.split())
    heavy = {"torch", "matplotlib", "numba", "scipy.optimize", "rerun"} & loaded
    assert not heavy, f"twin --help imports {sorted(heavy)}"


SERVE = """
import sys
import numpy as np
import infer_node.node as node
from twin.config import BearingConfig
from twin.service import defaults
est = node.load_estimator(defaults.MODEL)
node.InferNode(None, BearingConfig(), est).warm_up()
from twin.learn.estimator import BearingEstimator
from twin.physics.static import static_solution
sol, z = static_solution(BearingConfig(), 13000.0), np.zeros((3, 2))
ip, op, fe = (np.tile(a, (3, 1)) for a in (sol.ir_pos, sol.or_pos, sol.load))
p = BearingEstimator.load("default").predict(BearingConfig(), ip, z, op, z, fe)
assert 2000.0 < p.roller_loads.max() < 5000.0, p.roller_loads.max()
print("torch" in sys.modules, est.fast)
"""


@pytest.mark.parametrize("fast", ["1", "0"])
def test_serving_needs_no_torch(fast: str) -> None:
    """The inference node's start-up and the shipped models' fused pass import no torch (it costs the node
    1.3-1.5 s of start-up); with ``TWIN_FAST_INFERENCE=0`` the same script does (so the check can fail)."""
    env = {**os.environ, "TWIN_FAST_INFERENCE": fast}
    out = subprocess.run([sys.executable, "-c", SERVE], check=True, capture_output=True, text=True, cwd=ROOT,
                         env=env).stdout.split()
    assert out == (["False", "True"] if fast == "1" else ["True", "False"])


def public_definitions(path: Path) -> list[str]:
    """Names of public functions, methods and classes without a docstring in ``path``."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    missing = []

    def visit(body: list[ast.stmt], prefix: str) -> None:
        for node in body:
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
                if node.name.startswith("_"):
                    continue
                if ast.get_docstring(node) is None:
                    missing.append(prefix + node.name)
                if isinstance(node, ast.ClassDef):
                    visit(node.body, f"{prefix}{node.name}.")

    visit(tree.body, "")
    return missing


@pytest.mark.parametrize("path", [p for base in ("twin", *NODE_PACKAGES) for p in modules(ROOT / base)],
                         ids=lambda p: str(p.relative_to(ROOT)))
def test_public_definitions_have_docstrings(path: Path) -> None:
    """Every public function, method and class says in one line what it returns or does."""
    missing = public_definitions(path)
    assert not missing, f"{path.relative_to(ROOT)}: no docstring on {', '.join(missing)}"
