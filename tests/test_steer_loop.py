"""HAF-Steer in the simulator: offline buffer from a real demonstration, online episodes with
the controller in the loop, resume, a frozen VLA, steered evaluation and refusals."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from haf_drake.cli import main
from haf_drake.experiments.collect import collect
from haf_drake.experiments.steer_loop import check_recipe, steer_summary


@pytest.fixture(scope="module")
def toys(tmp_path_factory):
    """One short toy-storage rollout as a dataset and a tiny flow VLA trained on it for 3 steps."""
    root = tmp_path_factory.mktemp("steer")
    data = root / "toys"
    collect("toy_storage", 1, data, keep_failed=True, duration=2.5, progress=False)
    run = root / "vla"
    assert main(["train", "--policy", "flow", "--data", str(data), "--out", str(run), "--steps", "3",
                 "--batch-size", "4", "--language", "learned"]) == 0
    return root, data, run


def _fingerprint(run):
    from policies import checkpoint as ckpt
    from policies.steer.steering import vla_fingerprint

    return vla_fingerprint(ckpt.load(run).model)


def test_online_steering_resumes_and_keeps_the_vla_frozen(toys, capsys):
    root, data, run = toys
    out = root / "hs"
    before = _fingerprint(run)
    args = ["steer", "--vla", str(run), "--method", "haf-steer", "--task", "toy_storage", "--data", str(data),
            "--out", str(out), "--episodes", "1", "--duration", "2.2", "--bc-steps", "5", "--utd", "2",
            "--json", str(root / "hs.json")]
    assert main(args) == 0
    rows = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert len(rows) == 1 and rows[0]["decisions"] == 2          # chunks at ticks 0 and 40
    assert rows[0]["updates"] == 2 * 2 and rows[0]["jerk_rms"] is not None and np.isfinite(rows[0]["jerk_rms"])
    summary = json.loads((root / "hs.json").read_text())
    assert summary["offline_transitions"] == 2                      # decisions at frames 0 and 40 of 50
    trip = summary["round_trip"]                                     # both inverses of the truncation, compared
    assert set(trip["fills"]) == {"demonstrated", "zero", "noise"} and 0 < trip["energy_kept"] <= 1
    assert trip["fills"]["zero"]["relative"] == pytest.approx(trip["codec_relative"], rel=1e-5)
    assert trip["fills"]["noise"]["relative"] != trip["fills"]["zero"]["relative"]
    # Resume: the finished episode is kept, one more runs (its own seed).
    args[args.index("--episodes") + 1] = "2"
    assert main(args) == 0
    rows = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert [r["seed"] for r in rows] == [1000, 1001] and rows[1]["updates"] == 8
    assert _fingerprint(run) == before                              # the VLA's weights are untouched

    # The steered policy drives a rollout.
    assert main(["sim", "--task", "toy_storage", "--policy", f"flow:{run}", "--steer", str(out),
                 "--duration", "2.2", "--json", str(root / "sim.json")]) == 0
    sim = json.loads((root / "sim.json").read_text())
    assert sim["steer"] == str(out) and sim["chunks"] == 2

    # The same folder asked for another method is refused, and left as it was.
    assert main(["steer", "--vla", str(run), "--method", "dsrl", "--task", "toy_storage", "--data", str(data),
                 "--out", str(out), "--episodes", "1"]) == 2
    assert "method='haf-steer'" in capsys.readouterr().err
    for flag, value, message in (("--utd", "3", "utd=2"), ("--k", "4", "k=8"), ("--seed", "1", "seed=0")):
        assert main([*args, flag, value]) == 2                      # a resume with other settings: refused
        assert message in capsys.readouterr().err
    assert len((out / "episodes.jsonl").read_text().splitlines()) == 2


def test_noise_bc_has_no_online_episodes_and_dsrl_is_dc_only(toys):
    root, data, run = toys
    assert main(["steer", "--vla", str(run), "--method", "noise-bc", "--task", "toy_storage", "--data", str(data),
                 "--out", str(root / "nbc"), "--bc-steps", "5", "--json", str(root / "nbc.json")]) == 0
    assert json.loads((root / "nbc.json").read_text())["online_episodes"] == 0
    assert main(["steer", "--vla", str(run), "--method", "dsrl", "--task", "toy_storage", "--data", str(data),
                 "--out", str(root / "dsrl"), "--episodes", "0", "--bc-steps", "5"]) == 0
    meta = json.loads((root / "dsrl" / "steer.json").read_text())
    assert meta["codec"]["kind"] == "dsrl" and meta["act_dim"] == 25


def test_bc_early_stops_on_held_out_demonstrations(toys, capsys):
    """Two datasets (the same one twice): one demonstration is held out of the offline buffer,
    BC keeps the actor that fits it best; resuming with another hold-out is refused."""
    root, data, run = toys
    args = ["steer", "--vla", str(run), "--method", "noise-bc", "--task", "toy_storage", "--data", str(data),
            str(data), "--out", str(root / "nbc_es"), "--bc-steps", "120", "--bc-holdout", "1"]
    assert main(args) == 0
    meta = json.loads((root / "nbc_es" / "steer.json").read_text())
    assert meta["offline_transitions"] == 2 and meta["demonstrations"] == [str(data)] * 2   # 1 of 2 held out
    early = meta["bc_early_stopping"]
    assert early["held_out_demonstrations"] == 1 and [s for s, _ in early["holdout"]] == [0, 50, 100, 120]
    assert early["best_holdout_loss"] == min(loss for _, loss in early["holdout"])
    assert early["chunk_error"]["chunks"] == 2 and all(early["chunk_error"][k] > 0 for k in ("steered", "base"))
    summary = steer_summary(root / "nbc_es")
    assert summary["bc_best_step"] == early["best_step"]
    assert summary["bc_holdout_loss"]["end"] == early["holdout"][-1][1]
    args[args.index("--bc-holdout") + 1] = "0"
    assert main(args) == 2
    assert "bc_holdout=1" in capsys.readouterr().err
    args[args.index("--bc-holdout") + 1] = "2"
    args[args.index("--out") + 1] = str(root / "nbc_es2")
    assert main(args) == 2                                          # every demonstration held out
    assert "--bc-holdout 2: needs 0 <= N < 2" in capsys.readouterr().err


def test_recipe_check_of_runs_made_before_the_recipe_was_recorded(tmp_path):
    old = {"method": "haf-steer", "task": "toy_storage", "ood": False, "vla_fingerprint": "f", "bc_steps": 2000}
    ask = {**old, "demonstrations": ["data/toy_storage"], "bc_holdout": 0}
    check_recipe(old, ask, tmp_path)                              # one folder and no hold-out, as runs then had
    for change, message in (({"bc_holdout": 5}, "bc_holdout=0"), ({"demonstrations": ["a", "b"]}, "one unrecorded"),
                            ({"ood": True}, "ood=False"), ({"bc_steps": 300}, "bc_steps=2000")):
        with pytest.raises(ValueError, match=message):
            check_recipe(old, {**ask, **change}, tmp_path)
    with pytest.raises(ValueError, match="vla_fingerprint=None"):  # a missing identity key is refused
        check_recipe({k: v for k, v in old.items() if k != "vla_fingerprint"}, ask, tmp_path)
    made = {**ask, "demonstrations": [str(tmp_path / "d")]}        # folders compare as resolved paths
    check_recipe(made, {**ask, "demonstrations": [os.path.relpath(tmp_path / "d")]}, tmp_path)
    with pytest.raises(ValueError, match="demonstrations="):
        check_recipe(made, {**ask, "demonstrations": [str(Path(tmp_path / "e"))]}, tmp_path)


def test_steer_run_for_another_vla_or_task_data_is_refused(toys, tmp_path, capsys):
    root, data, run = toys
    other = tmp_path / "other"
    assert main(["train", "--policy", "flow", "--data", str(data), "--out", str(other), "--steps", "3",
                 "--batch-size", "4", "--seed", "1", "--language", "learned"]) == 0
    nbc = root / "nbc2"
    assert main(["steer", "--vla", str(run), "--method", "noise-bc", "--task", "toy_storage", "--data", str(data),
                 "--out", str(nbc), "--bc-steps", "2"]) == 0
    capsys.readouterr()
    refused = {"made for VLA weights": ["sim", "--task", "toy_storage", "--policy", f"flow:{other}", "--steer",
                                        str(nbc), "--duration", "0.5"],
               "holds demonstrations of 'toy_storage', not 'basket_transfer'": [
                   "steer", "--vla", str(run), "--method", "noise-bc", "--task", "basket_transfer", "--data",
                   str(data), "--out", str(tmp_path / "x")],
               "steers a flow or HAF VLA": ["sim", "--task", "toy_storage", "--policy", "scripted",
                                            "--steer", str(nbc)]}
    for message, argv in refused.items():
        assert main(argv) == 2
        assert message in capsys.readouterr().err


def test_figure7_grid_runs_every_cell_and_resumes(toys, tmp_path, capsys):
    """Base / Noise BC / HAF-Steer, ID and OOD, one held-out seed each: every cell is steered and
    evaluated; a rerun redoes nothing; the table and the bars are written."""
    root, data, run = toys
    data_root = tmp_path / "data"
    data_root.mkdir()
    (data_root / "toy_storage").symlink_to(data)
    out = tmp_path / "fig7"
    argv = ["figure7", "--vla", f"flow:{run}", "--tasks", "toy_storage", "--methods", "base,noise-bc,haf-steer",
            "--seeds", "100", "--episodes", "1", "--duration", "2.2", "--bc-steps", "3", "--utd", "1",
            "--data-root", str(data_root), "--out", str(out)]
    assert main(argv) == 0
    result = json.loads((out / "figure7.json").read_text())
    cells = {(c["ood"], c["method"]): c for c in result["cells"]}
    assert set(cells) == {(o, m) for o in (False, True) for m in ("base", "noise-bc", "haf-steer")}
    assert all(c["rollouts"] == 1 and c["jerk_rms"] is not None for c in cells.values())
    assert cells[(True, "haf-steer")]["online_episodes"] == 1 and cells[(True, "noise-bc")]["online_episodes"] == 0
    ood_eval = json.loads((out / "eval" / f"flow-{run.name}" / "toy_storage-ood" / "haf-steer.json").read_text())
    assert ood_eval["ood"] and ood_eval["rollouts"][0]["time_limit_s"] == 2.2
    steer_meta = json.loads((out / "steer" / f"flow-{run.name}" / "toy_storage-ood" / "haf-steer" / "steer.json")
                            .read_text())
    assert steer_meta["ood"] is True
    table = (out / "figure7.md").read_text()
    assert "| Base model | Noise BC | HAF-Steer |" in table and "OOD" in table
    assert "| HAF-Steer: score; milestones 1/2/3; closest, m |" in table
    assert all(len(c["milestones"]) == 3 for c in cells.values())
    assert (out / "figure7.png").stat().st_size > 1000
    stamps = {p: p.stat().st_mtime_ns for p in (out / "eval").rglob("*.json")}
    assert len(stamps) == 6
    for heavy in ("agent.safetensors", "online_state.pt"):           # a clone has only the small files
        for p in (out / "steer").rglob(heavy):
            p.unlink()
    assert main(argv) == 0                                            # resumed: nothing reruns
    assert {p: p.stat().st_mtime_ns for p in (out / "eval").rglob("*.json")} == stamps
    again = {(c["ood"], c["method"]): c for c in json.loads((out / "figure7.json").read_text())["cells"]}
    assert again == cells
    report = argv + ["--report"]                                     # runs nothing, names what is missing
    report[report.index("--methods") + 1] = "base,dsrl,noise-bc,haf-steer"
    assert main(report) == 0
    reported = json.loads((out / "figure7.json").read_text())
    assert reported["missing"] == [f"flow-{run.name}/toy_storage{o}/dsrl" for o in ("", "-ood")]
    assert {(c["ood"], c["method"]): c for c in reported["cells"]} == cells
    assert not (out / "steer" / f"flow-{run.name}" / "toy_storage" / "dsrl").exists()
    subset = report.copy()                                           # a run over part of the grid keeps the rest
    subset[subset.index("--methods") + 1] = "base"
    assert main(subset) == 0
    assert json.loads((out / "figure7.json").read_text()) == reported
    before = (out / "figure7.json").read_text()
    assert main([*report, "--dart"]) == 2                            # finished cells of another recipe: refused
    assert "demonstrations=" in capsys.readouterr().err and (out / "figure7.json").read_text() == before
    empty = tmp_path / "empty"                                       # nothing finished: the JSON says so
    assert main([*report[:report.index("--out")], "--out", str(empty), "--report"]) == 0
    assert len(json.loads((empty / "figure7.json").read_text())["missing"]) == 8
    assert not (empty / "figure7.png").exists()
    assert main(["figure7", "--vla", f"act:{run}", "--out", str(out)]) == 2
    assert "expected flow:RUN or haf:RUN" in capsys.readouterr().err


def test_figure7_rows_follow_the_papers_task_order():
    """Toy Storage before Basket Transfer (the paper's order), other tasks after; ID before OOD."""
    from haf_drake.experiments.figure7 import _cell_order

    rows = [{"backbone": "flow-a", "task": t, "ood": o, "method": m}
            for t in ("basket_transfer", "a_task", "toy_storage") for o in (True, False) for m in ("haf-steer", "base")]
    order = [(r["task"], r["ood"], r["method"]) for r in sorted(rows, key=_cell_order)]
    assert [t for t, _, _ in order[::4]] == ["toy_storage", "basket_transfer", "a_task"]
    assert order[:4] == [("toy_storage", False, "base"), ("toy_storage", False, "haf-steer"),
                         ("toy_storage", True, "base"), ("toy_storage", True, "haf-steer")]
