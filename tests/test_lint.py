"""The tree is clean under the linter configured in pyproject.toml (ruff: pyflakes, pycodestyle,
import order)."""

import subprocess
import sys
from pathlib import Path


def test_ruff_finds_nothing():
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, "-m", "ruff", "check", "--output-format", "concise", str(root)],
                         capture_output=True, text=True, cwd=root)
    assert out.returncode == 0, out.stdout + out.stderr


def test_the_version_has_one_source():
    import importlib.metadata
    import tomllib

    import haf_drake

    project = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())["project"]
    assert "version" not in project and "version" in project["dynamic"]     # read from haf_drake.__version__
    assert importlib.metadata.version("haf-drake") == haf_drake.__version__
