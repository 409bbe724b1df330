"""The layering contract (pyproject [tool.importlinter], run by `make lint`) holds on this tree
and breaks on a forbidden import: a copy of the tree with one import injected fails the check
and names the contract and the offending line."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
ROOMS = ("duss", "cvpf", "sitl", "swarmlink", "swarmconfig", "agent", "gcs", "flightlog", "report")
LINT_IMPORTS = Path(sys.executable).parent / "lint-imports"


def tree_copy(dest: Path) -> Path:
    for room in ROOMS:
        shutil.copytree(ROOT / room, dest / room, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", dest / "pyproject.toml")
    return dest


def lint_imports(tree: Path) -> subprocess.CompletedProcess[str]:
    """lint-imports on `tree` (its copy of the packages first on the path)."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    return subprocess.run(
        [str(LINT_IMPORTS), "--no-cache"],
        cwd=tree,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


def inject(path: Path, line: str) -> None:
    path.write_text(path.read_text() + f"\n{line}  # injected by tests/test_layering.py\n")


def test_the_tree_keeps_the_contract(tmp_path: Path) -> None:
    out = lint_imports(tree_copy(tmp_path))
    assert out.returncode == 0, out.stdout + out.stderr
    assert "0 broken" in out.stdout


@pytest.mark.parametrize(
    "module, line, contract",
    [
        ("cvpf/law.py", "import swarmconfig", "cvpf imports nothing of ours BROKEN"),
        ("sitl/physics.py", "import swarmlink", "sitl knows nothing of the other rooms BROKEN"),
        ("gcs/model.py", "import agent.states", "gcs and agent never import each other BROKEN"),
        (
            "agent/frames.py",
            "import duss.stack",
            "only duss/ composes: rooms import only its leaves BROKEN",
        ),
        ("flightlog/reader.py", "import duss.errors", "flightlog imports nothing of ours BROKEN"),
        (
            "agent/frames.py",
            "from cvpf.law import vehicle_step",
            "cvpf is used through its exports only BROKEN",
        ),
    ],
)
def test_a_forbidden_import_breaks_the_contract(
    tmp_path: Path, module: str, line: str, contract: str
) -> None:
    tree = tree_copy(tmp_path)
    inject(tree / module, line)
    out = lint_imports(tree)
    print(out.stdout[-1500:])
    assert out.returncode != 0
    assert contract in out.stdout, out.stdout
    importer = module.removesuffix(".py").replace("/", ".")
    assert importer in out.stdout  # the report names the offending module
