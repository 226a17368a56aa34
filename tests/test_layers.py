"""The import layers README.md states ("Where things are"): each module imports only those below it.

Read from the sources (every ``import`` in a module, at its top or inside a function;
``if TYPE_CHECKING:`` blocks excepted), so an upward import fails here even when it is
deferred to a call.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"

#: the packages of ffsm, bottom first; a package may import those of its level and below
PACKAGES = [{"errors", "_cache", "_status", "_files", "_pure"}, {"lie"}, {"model"}, {"algorithms"}, {"control"},
            {"sim"}, {"scenario", "results"}, {"study", "precompile"}, {"sweep"}, {"robustness"}, {"pages"}, {"tune"},
            {"cli"}]
#: inside the packages that README.md describes, bottom first
INSIDE = {
    "model": [{"perturb"}, {"model"}, {"builders", "mount", "payload", "wheels", "thrusters"}, {"urdf"}],
    "control": [{"funnel", "task", "trajectory"}, {"kernels"}, {"base"}, {"ppsmc", "ppastdo", "baselines"},
                {"sample"}],
    "sim": [{"plant_kernels", "thruster_kernels", "features", "integrator", "world", "capture", "wheel_sizing"},
            {"wheel_kernels"}, {"loop"}, {"simulate"}, {"sizing"}, {"gain_check"}, {"wheel_capacity"}],
    "sweep": [{"plan"}, {"job"}, {"store"}, {"execute"}, {"report"}, {"run"}],
    "tune": [{"page"}, {"search"}],
}


def _module_name(path: Path) -> tuple[str, ...]:
    parts = path.relative_to(SRC).with_suffix("").parts
    return parts[:-1] if parts[-1] == "__init__" else parts


def _type_checking_nodes(tree: ast.AST) -> set[int]:
    skip = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skip.update(id(n) for stmt in node.body for n in ast.walk(stmt))
    return skip


def imports() -> list[tuple[tuple[str, ...], tuple[str, ...], str, int]]:
    """(importing module, imported module, imported name or "", line) for every ffsm import in src/ffsm."""
    out = []
    for path in sorted((SRC / "ffsm").rglob("*.py")):
        mod = _module_name(path)
        package = mod if path.name == "__init__.py" else mod[:-1]
        tree = ast.parse(path.read_text(encoding="utf-8"))
        skip = _type_checking_nodes(tree)
        for node in ast.walk(tree):
            if id(node) in skip:
                continue
            if isinstance(node, ast.Import):
                out += [(mod, tuple(a.name.split(".")), "", node.lineno) for a in node.names
                        if a.name.split(".")[0] == "ffsm"]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package[: len(package) - node.level + 1]
                    target = base + (tuple(node.module.split(".")) if node.module else ())
                else:
                    target = tuple((node.module or "").split("."))
                if target[0] != "ffsm":
                    continue
                for a in node.names:
                    sub = target + (a.name,)
                    is_module = (SRC.joinpath(*sub).with_suffix(".py").exists() or SRC.joinpath(*sub).is_dir())
                    out.append((mod, sub, "", node.lineno) if is_module else (mod, target, a.name, node.lineno))
    return out


def _level(layers: list[set[str]], name: str) -> int | None:
    return next((i for i, names in enumerate(layers) if name in names), None)


def test_the_packages_import_only_those_below_them():
    upward = []
    for mod, target, _name, line in imports():
        if len(mod) < 2 or len(target) < 2 or mod[1] == target[1]:
            continue  # the package's façade (ffsm/__init__) and imports inside one package
        a, b = _level(PACKAGES, mod[1]), _level(PACKAGES, target[1])
        if a is not None and b is not None and b > a:
            upward.append(f"{'.'.join(mod)}:{line} imports {'.'.join(target)}")
    assert not upward, "\n".join(upward)


@pytest.mark.parametrize("package", sorted(INSIDE))
def test_inside_a_package_nothing_imports_upward(package):
    layers = INSIDE[package]
    assert {p.stem for p in (SRC / "ffsm" / package).glob("*.py")} - {"__init__"} == set().union(*layers), \
        f"README.md's layers of {package} name every module of it"
    upward = []
    for mod, target, _name, line in imports():
        if mod[:2] != ("ffsm", package) or target[:2] != ("ffsm", package) or len(mod) < 3 or len(target) < 3:
            continue
        if _level(layers, target[2]) > _level(layers, mod[2]):
            upward.append(f"{'.'.join(mod)}:{line} imports {'.'.join(target)}")
    assert not upward, "\n".join(upward)


def test_no_package_imports_a_private_name_of_another():
    private = [f"{'.'.join(mod)}:{line} imports {'.'.join(target)}{'.' + name if name else ''}"
               for mod, target, name, line in imports()
               if len(mod) > 1 and len(target) > 1 and mod[1] != target[1]
               and (name.startswith("_") and name != "__version__"
                    or any(p.startswith("_") for p in target[2:]))]
    assert not private, "\n".join(private)
