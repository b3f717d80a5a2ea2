"""The import contracts of pyproject.toml ([tool.importlinter]): stages, lower layers and
``mvdhpe.rounds`` never import the command line, the pipeline or the benchmarks; association,
calibration, reconstruction and detection are independent of each other (``mvdhpe.rounds``
combines them); benchmark families are independent."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest


def test_import_contracts_hold():
    pytest.importorskip("importlinter", reason="import-linter (extra 'test') is not installed")
    root = Path(__file__).resolve().parents[1]
    code = "import sys; from importlinter.cli import lint_imports_command; sys.exit(lint_imports_command())"
    done = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-2000:]
    assert "4 kept, 0 broken" in done.stdout
