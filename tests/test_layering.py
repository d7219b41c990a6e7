"""The dependency DAG navscope -> recorders -> estimators (DESIGN.md), checked on the sources."""

import ast
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
STDLIB = set(sys.stdlib_module_names)
RULES = {
    # package: (forbidden first-party packages, allowed third-party packages or None = any)
    "estimators": ({"recorders", "navscope"}, {"numpy", "scipy", "numba"}),
    "recorders": ({"navscope"}, None),
    "navscope": (set(), None),
}
FORBIDDEN_ANYWHERE_IN_ESTIMATORS = {"rerun", "mcap", "serial", "mcap_ros2", "pymap3d"}


def _imports(path: Path):
    tree = ast.parse(path.read_text(), str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name.split(".")[0], node.lineno
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.module.split(".")[0], node.lineno


@pytest.mark.parametrize("package", sorted(RULES))
def test_layering(package):
    forbidden, allowed = RULES[package]
    bad = []
    for path in sorted((REPO / package).rglob("*.py")):
        for name, line in _imports(path):
            first_party = name in RULES
            if name in forbidden:
                bad.append(f"{path.relative_to(REPO)}:{line} imports {name}")
            elif allowed is not None and not first_party and name not in STDLIB \
                    and name not in allowed:
                bad.append(f"{path.relative_to(REPO)}:{line} imports third-party {name}")
    assert not bad, "layering violated:\n" + "\n".join(bad)


def test_checker_catches_a_violation(tmp_path):
    bad = tmp_path / "x.py"
    bad.write_text("import rerun\nfrom recorders import cdr\n")
    names = {n for n, _ in _imports(bad)}
    assert names & FORBIDDEN_ANYWHERE_IN_ESTIMATORS and "recorders" in names
