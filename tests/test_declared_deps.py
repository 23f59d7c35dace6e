"""Every third-party package the program imports is declared in pyproject.toml.

The imports are read with ``ast`` from every folder of the package (pyproject's
package-dir), lazy imports inside functions included; each top-level module is
mapped to the distribution that installs it (``importlib.metadata``), and that
distribution must be among the dependencies or an extra's.
"""

from __future__ import annotations

import ast
import functools
import importlib.metadata
import re
import sys
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _declared() -> set[str]:
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    reqs = [*project["dependencies"], *(r for extra in project["optional-dependencies"].values()
                                        for r in extra)]
    return {_norm(re.match(r"[A-Za-z0-9._-]+", r).group()) for r in reqs}


@functools.cache
def _imported() -> dict[str, list[str]]:
    """Top-level module -> files that import it, over the package's folders (parsed once
    for both tests: neither changes it)."""
    dirs = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"][
        "package-dir"].values()
    out: dict[str, list[str]] = {}
    for d in sorted(set(dirs)):
        for f in sorted((REPO / d).rglob("*.py")):
            for node in _statements(ast.parse(f.read_text(), str(f)).body):
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                else:
                    continue
                for n in names:
                    out.setdefault(n.split(".")[0], []).append(str(f.relative_to(REPO)))
    return out


def _statements(body: list[ast.stmt]):
    """Every statement of ``body`` and of the blocks nested in it (functions, classes, if,
    try, with, loops, match): where an import can be.  Not ast.walk, which visits every
    expression too (half of the parse's cost again, for no import)."""
    for node in body:
        yield node
        for block in ("body", "orelse", "finalbody", "handlers", "cases"):
            yield from _statements(getattr(node, block, ()))


def test_every_third_party_import_is_declared():
    dists = importlib.metadata.packages_distributions()
    declared = _declared()
    missing = {}
    for mod, files in _imported().items():
        if mod in sys.stdlib_module_names or mod == "telerecon":
            continue
        owners = {_norm(d) for d in dists.get(mod, [mod])}
        if not owners & declared:
            missing[mod] = (sorted(owners), sorted(set(files)))
    assert not missing, f"imported but not declared in pyproject.toml: {missing}"


def test_the_checker_sees_lazy_and_direct_imports():
    mods = _imported()
    assert "robot/mjc.py" in mods["llvmlite"]  # a direct import of numba's own llvmlite
    assert "telerecon/sweeps.py" in mods["psutil"]  # inside a function
    assert {"llvmlite", "scipy", "psutil", "distributed"} <= _declared()
