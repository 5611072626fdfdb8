"""Dependencies run one way: ``baselines`` builds on ``formation_env``, never the reverse."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "formation_env"

IMPORT_ALL = """
import importlib, pkgutil, sys
import formation_env
for m in pkgutil.walk_packages(formation_env.__path__, "formation_env."):
    importlib.import_module(m.name)
import gymnasium
gymnasium.make("formation_env/FormationJoint-v0", num_uavs=2, max_cycles=3).reset(seed=0)
print(sorted(n for n in sys.modules if n == "baselines" or n.startswith("baselines.")))
"""


def test_importing_every_formation_env_module_loads_no_baselines_module() -> None:
    r = subprocess.run([sys.executable, "-c", IMPORT_ALL], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "[]"


def test_no_formation_env_source_imports_baselines() -> None:
    """Also the lazy imports inside functions, which importing the modules does not run."""
    offenders = []
    for path in sorted(PACKAGE.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            offenders += [f"{path.name}:{node.lineno} {n}" for n in names if n.split(".")[0] == "baselines"]
    assert offenders == []
