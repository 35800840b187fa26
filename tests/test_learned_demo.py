"""Slow: `make demo` from the committed checkpoint finishes its held-out seed, as the evaluation did."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[1]


def test_learned_demo_finishes_basket_transfer(tmp_path):
    from haf_drake.cli import LEARNED_DEMO

    out = subprocess.run([sys.executable, "-m", "haf_drake.cli", "demo", "--json", str(tmp_path / "demo.json"),
                          "--record", str(tmp_path / "demo.html")], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]
    r = json.loads((tmp_path / "demo.json").read_text())
    assert (r["task"], r["seed"], r["policy"], r["samples"]) == (LEARNED_DEMO["task"], LEARNED_DEMO["seed"],
                                                                 LEARNED_DEMO["policy"], LEARNED_DEMO["samples"])
    assert r["score"] == 100.0 and r["milestones"] == [True, True, True] and not r["fell"]
    evaluated = json.loads((ROOT / "results/eval_flow_gaze_hand_focus_basket_s8.json").read_text())
    row = next(x for x in evaluated["rollouts"] if x["seed"] == LEARNED_DEMO["seed"])
    assert r["closest_grasp_m"] == pytest.approx(row["closest_grasp_m"], abs=1e-6)   # the same rollout
    assert (tmp_path / "demo.html").stat().st_size > 1e6
