"""The layout of DESIGN.md ("Layers"): a package imports only packages below it, and nodes never import each
other, imports inside functions included. `lint-imports` checks the contracts of .importlinter on the sources."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from conftest import REPO


def test_packages_import_only_the_layers_below_and_nodes_not_each_other():
    lint = Path(sys.executable).with_name("lint-imports")
    result = subprocess.run([str(lint), "--no-cache"], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, f"lint-imports found broken contracts:\n{result.stdout}\n{result.stderr}"
