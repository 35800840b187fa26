"""Where things live: the repo's models, the example-robot-data share folder, the local cache."""

from __future__ import annotations

import os
import sys
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]     # haf_drake/sim/paths.py
MODELS_DIR = REPO_ROOT / "models"
SCENARIOS_DIR = MODELS_DIR / "scenarios"
CONTROLLERS_DIR = MODELS_DIR / "controllers"   # per-robot ControllerConfig overrides


def cache_dir() -> Path:
    """Local cache for converted meshes and prepared URDFs (never committed)."""
    root = os.environ.get("HAF_DRAKE_CACHE")
    path = Path(root) if root else Path.home() / ".cache" / "haf-drake"
    path.mkdir(parents=True, exist_ok=True)
    return path


def example_robot_data_dir() -> Path:
    """The `robots/` folder installed by the example-robot-data package (cmeel layout)."""
    candidates = [Path(p) / "cmeel.prefix" / "share" / "example-robot-data" / "robots" for p in sys.path if p]
    candidates.append(Path(sys.prefix) / "share" / "example-robot-data" / "robots")
    for path in candidates:
        if path.is_dir():
            return path
    raise FileNotFoundError(
        "example-robot-data is not installed (pip install example-robot-data); looked in "
        + ", ".join(str(c) for c in candidates[:3])
    )
