"""Bad input swept over every subcommand: each is refused before any work starts, with a non-zero
exit, a message naming the culprit, and no traceback (issue 19).

Every case runs `haf_drake.cli.main` in-process with the entry points of real work (simulation,
rollouts, training, steering, Figure 7 cells) replaced by a tripwire, so a check that fires too
late fails the case instead of starting a simulation.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

# Imported before any tripwire is set: a module importing a patched function by name while the
# patch is on would keep the tripwire for the rest of the session.
import haf_drake.experiments.collect  # noqa: F401
import haf_drake.experiments.evaluate  # noqa: F401
import haf_drake.experiments.figure7  # noqa: F401
import haf_drake.experiments.steer_loop  # noqa: F401
import haf_drake.tasks.gym_env  # noqa: F401
import haf_drake.tasks.rollout  # noqa: F401
from haf_drake.cli import build_parser, main
from haf_drake.experiments import argtypes
from haf_drake.experiments.report import write_json

SUBCOMMANDS = {"sim", "collect", "regenerate", "train", "probe", "export", "dataset", "eval", "steer", "figure7",
               "demo", "pushes", "bench"}

TRAIN = ["train", "--policy", "flow", "--data", "{root}/dataset", "--out", "{root}/new_run"]
STEER = ["steer", "--vla", "{root}/ck_text", "--method", "haf-steer", "--task", "toy_storage",
         "--out", "{root}/new_steer"]
COLLECT = ["collect", "--task", "toy_storage", "--episodes", "2", "--out", "{root}/new_data"]
FIGURE7 = ["figure7", "--vla", "flow:{root}/ck_text", "--out", "{root}/new_grid"]
TASK = ["sim", "--task", "toy_storage"]
EVAL = ["eval", "--tasks", "toy_storage", "--seeds", "1"]

# (arguments, what the message must name); {root} is the folder of the artifacts below.
CASES = [
    # --- top level
    (["fly"], ["'fly'"]),
    ([], ["COMMAND"]),
    # --- sim: scenarios
    (["sim", "--scenario", "moonwalk"], ["moonwalk", "stand_push"]),
    (["sim", "--scenario", "{root}/until.yaml"], ["until.yaml", "commands[0]", "until"]),
    (["sim", "--scenario", "{root}/push.yaml"], ["push.yaml", "pushes[0]", "duration"]),
    (["sim", "--scenario", "{root}/robot.yaml"], ["robot.yaml", "'atlas'"]),
    (["sim", "--scenario", "{root}/broken.yaml"], ["broken.yaml", "not valid YAML"]),
    (["sim", "--scenario", "{root}/nan.yaml"], ["nan.yaml", "duration"]),
    (["sim", "--robot", "atlas"], ["--robot", "'atlas'", "talos"]),
    (["sim", "--duration", "0"], ["--duration", "'0'"]),
    (["sim", "--duration", "nan"], ["--duration", "'nan'"]),
    (["sim", "--duration", "soon"], ["--duration", "'soon'"]),
    (["sim", "--seed", "-1"], ["--seed", "'-1'"]),
    (["sim", "--seeds", "abc"], ["--seeds", "'abc'"]),
    (["sim", "--seeds", "9-3"], ["--seeds", "9-3", "A <= B"]),
    (["sim", "--seeds", "0-99999999999"], ["--seeds"]),
    (["sim", "--qp-solver", "cplex"], ["--qp-solver", "cplex"]),
    (["sim", "--policy", "flow:x"], ["--policy", "--task"]),
    (["sim", "--latency", "0.1"], ["--latency", "--task"]),
    # --- sim --task
    (["sim", "--task", "dishes"], ["dishes", "toy_storage"]),
    ([*TASK, "--noise", "nan"], ["--noise", "'nan'"]),
    ([*TASK, "--noise", "-0.1"], ["--noise", "'-0.1'"]),
    ([*TASK, "--latency", "sometimes"], ["--latency", "sometimes"]),
    ([*TASK, "--latency", "-1"], ["--latency", "'-1'"]),
    ([*TASK, "--policy", "pi0"], ["pi0", "scripted"]),
    ([*TASK, "--policy", "flow:{root}/nowhere"], ["nowhere"]),
    ([*TASK, "--policy", "flow:{root}/ck_five"], ["ck_five/config.json"]),
    ([*TASK, "--steer", "{root}/steer_run"], ["--steer", "scripted"]),
    # --- sim outputs
    (["sim", "--json", "{root}/a_dir"], ["--json", "a_dir", "folder"]),
    (["sim", "--json", "{root}/a_file/out.json"], ["--json", "a_file", "is a file"]),
    (["sim", "--json", ""], ["--json", "empty"]),
    (["sim", "--record", "{root}/a_dir"], ["--record", "a_dir"]),
    (["sim", "--json", "{root}/eval.json"], ["eval.json", "haf-drake eval", "--force"]),
    (["sim", "--json", "{root}/garbage.json"], ["garbage.json", "no haf-drake result"]),
    # --- collect
    ([*COLLECT[:4], "0", *COLLECT[5:]], ["--episodes", "'0'"]),
    ([*COLLECT[:4], "-3", *COLLECT[5:]], ["--episodes", "'-3'"]),
    (["collect", "--task", "dishes", "--episodes", "2", "--out", "{root}/x"], ["dishes"]),
    (["collect", "--task", "toy_storage", "--out", "{root}/x"], ["--episodes"]),
    (COLLECT + ["--samples", "2"], ["samples", "--takeover"]),
    ([*COLLECT, "--stance-noise", "-0.1"], ["--stance-noise", "'-0.1'"]),
    ([*EVAL, "--blind"], ["blind", "flow or HAF VLA"]),
    (["eval", "--policy", "flow:{root}/ck_vision", "--blind", "--execute", "8", *EVAL[1:]],
     ["blind", "ck_vision", "vision model"]),
    ([*COLLECT, "--stance-noise", "0.04", "--takeover", "flow:{root}/ck_vision"], ["stance noise", "takeover"]),
    ([*COLLECT, "--restep"], ["restep", "stance noise"]),
    ([*EVAL, "--guidance", "0.5"], ["--guidance", "'0.5'"]),
    ([*EVAL, "--guidance", "2"], ["guidance", "single-stage flow VLA", "scripted"]),
    (["sim", "--guidance", "2"], ["--guidance", "--task"]),
    ([*EVAL, "--guide", "move"], ["guidance", "single-stage flow VLA", "scripted"]),
    # --- regenerate
    (["regenerate", "{root}/nowhere", "--out", "{root}/x"], ["nowhere", "not a dataset folder"]),
    (["regenerate", "{root}/dataset"], ["--out"]),
    (["regenerate", "{root}/dataset", "--out", "{root}/dataset"], ["another folder"]),
    ([*COLLECT[:-1], "{root}/a_file"], ["--out", "a_file", "not a folder"]),
    ([*COLLECT[:-1], "{root}/a_run"], ["--out", "a_run", "training run", "--force"]),
    ([*COLLECT[:-1], "{root}/steer_run"], ["steer_run", "steer run"]),
    ([*COLLECT, "--noise", "nan"], ["--noise"]),
    ([*COLLECT, "--first-seed", "-1"], ["--first-seed", "'-1'"]),
    ([*COLLECT, "--duration", "-2"], ["--duration", "'-2'"]),
    ([*COLLECT, "--switch-window", "9-3"], ["--switch-window", "9-3"]),
    ([*COLLECT, "--workers", "0"], ["--workers", "'0'"]),
    ([*COLLECT, "--backend", "threads"], ["--backend", "threads"]),
    ([*COLLECT, "--takeover", "pi0"], ["pi0"]),
    ([*COLLECT, "--takeover", "flow:{root}/ck_binary"], ["ck_binary/config.json"]),
    ([*COLLECT, "--json", "{root}/sim.json"], ["sim.json", "haf-drake sim"]),
    # --- train
    ([*TRAIN, "--steps", "0"], ["--steps", "'0'"]),
    ([*TRAIN, "--batch-size", "0"], ["--batch-size", "'0'"]),
    ([*TRAIN, "--lr", "nan"], ["--lr", "'nan'"]),
    ([*TRAIN, "--lr", "0"], ["--lr", "'0'"]),
    ([*TRAIN, "--horizon", "0"], ["--horizon", "'0'"]),
    ([*TRAIN, "--threads", "0"], ["--threads", "'0'"]),
    ([*TRAIN, "--image-size", "-64"], ["--image-size", "'-64'"]),
    ([*TRAIN, "--image-dropout", "1.5"], ["--image-dropout", "'1.5'", "<= 1"]),
    ([*TRAIN, "--val-episodes", "-1"], ["--val-episodes", "'-1'"]),
    ([*TRAIN, "--patience", "0"], ["--patience", "'0'"]),
    ([*TRAIN, "--cache-gb", "-1"], ["--cache-gb", "'-1'"]),
    ([*TRAIN, "--seed", "-5"], ["--seed", "'-5'"]),
    ([*TRAIN, "--config", "huge"], ["--config", "huge"]),
    ([*TRAIN, "--language", "klingon"], ["--language", "klingon"]),
    (["train", "--policy", "gpt", *TRAIN[3:]], ["--policy", "gpt"]),
    ([*TRAIN[:-1], "{root}/dataset"], ["--out", "dataset", "holds a dataset"]),
    ([*TRAIN[:-1], "{root}/steer_run"], ["--out", "steer run"]),
    ([*TRAIN[:-1], "{root}/a_file"], ["--out", "a_file"]),
    (["train", "--policy", "flow", "--data", "{root}/ds_binary", "--out", "{root}/r"], ["ds_binary/meta/info.json"]),
    (["train", "--policy", "flow", "--data", "{root}/ds_five", "--out", "{root}/r"], ["ds_five/meta/info.json"]),
    (["train", "--policy", "flow", "--data", "{root}/a_dir", "--out", "{root}/r"], ["a_dir", "not a LeRobot dataset"]),
    ([*TRAIN, "--init", "{root}/ck_text"], ["ck_text/config.json"]),
    ([*TRAIN, "--aux-oracle", "0"], ["--aux-oracle", "'0'"]),
    ([*TRAIN, "--loss-weight", "move"], ["--loss-weight", "'move'", "NAME=W"]),
    ([*TRAIN, "--time-distribution", "gamma"], ["--time-distribution", "gamma", "beta"]),
    (["train", "--policy", "act", *TRAIN[3:], "--time-distribution", "beta"], ["--time-distribution", "ACT"]),
    ([*TRAIN, "--loss-weight", "move=-2"], ["--loss-weight", "W > 0"]),
    ([*TRAIN, "--source-weight", "datset=3"], ["--source-weight", "'datset'", "not one of the --data folders",
                                                "dataset"]),
    ([*TRAIN, "--aux-oracle", "0.5", "--oracle"], ["--aux-oracle", "without --oracle"]),
    (["train", "--policy", "haf", *TRAIN[3:], "--aux-oracle", "0.5"], ["--aux-oracle", "--policy flow"]),
    ([*TRAIN, "--init", "{root}/nowhere"], ["nowhere"]),
    ([*TRAIN, "--json", "{root}/eval.json"], ["eval.json", "haf-drake eval"]),
    # --- export
    (["probe", "{root}/nowhere", "--data", "{root}/dataset"], ["nowhere", "no such folder"]),
    (["probe", "{root}/ck_text", "--data", "{root}/dataset"], ["ck_text/config.json"]),
    (["probe", "{root}/ck_text", "--data", "{root}/dataset", "--execute", "0"], ["--execute", "'0'"]),
    (["probe", "{root}/ck_text", "--data", "{root}/dataset", "--ablate", "blur"], ["--ablate", "image-swap"]),
    (["probe", "{root}/ck_vision", "--data", "{root}/dataset", "--ablate", "oracle-swap"],
     ["oracle-swap", "ck_vision", "not an oracle-perception model"]),
    (["export", "{root}/nowhere", "{root}/half"], ["nowhere", "no such folder"]),
    (["export", "{root}/ck_text", "{root}/half"], ["ck_text/config.json"]),
    (["export", "{root}/ck_text", "{root}/dataset"], ["dataset", "not a checkpoint"]),
    # --- dataset
    (["dataset", "{root}/nowhere"], ["nowhere", "not a LeRobot dataset"]),
    (["dataset", "{root}/ds_binary"], ["ds_binary/meta/info.json", "codec"]),
    (["dataset", "{root}/ds_five"], ["ds_five/meta/info.json"]),
    (["dataset", "{root}/dataset"], ["dataset/meta/stats.json"]),
    (["dataset", "{root}/dataset", "--horizon", "0"], ["--horizon", "'0'"]),
    (["dataset", "{root}/dataset", "--json", "{root}/a_dir"], ["--json", "a_dir"]),
    # --- eval
    (["eval", "--tasks", "toy_storage,dishes"], ["dishes", "ball_tossing"]),
    (["eval", "--tasks", ","], ["--tasks"]),
    (["eval", "--seeds", "0"], ["--seeds", "'0'"]),
    (["eval", "--seeds", "abc"], ["--seeds", "'abc'"]),
    (["eval", "--seeds", "3-1"], ["--seeds", "3-1"]),
    (["eval", "--seeds", "1,1"], ["--seeds", "twice"]),
    ([*EVAL, "--execute", "0"], ["--execute", "'0'"]),
    ([*EVAL, "--samples", "0"], ["--samples", "'0'"]),
    ([*EVAL, "--latency", "nan"], ["--latency", "nan"]),
    ([*EVAL, "--workers", "0"], ["--workers", "'0'"]),
    ([*EVAL, "--robot", "atlas"], ["--robot", "atlas"]),
    ([*EVAL, "--policy", "pi0"], ["pi0"]),
    ([*EVAL, "--policy", "flow:{root}/nowhere"], ["nowhere"]),
    ([*EVAL, "--policy", "haf:{root}/ck_text"], ["ck_text/config.json"]),
    ([*EVAL, "--policy", "haf:{root}/ck_binary"], ["ck_binary/config.json"]),
    ([*EVAL, "--policy", "haf:{root}/ck_five"], ["ck_five/config.json"]),
    ([*EVAL, "--policy", "flow:{root}/ck_fields"], ["ck_fields/config.json", "model_kind"]),
    ([*EVAL, "--policy", "flow:{root}/ck_types"], ["ck_types/config.json", "state_dim"]),
    ([*EVAL, "--policy", "flow:{root}/ck_layout"], ["ck_layout/config.json", "action_layout"]),
    ([*EVAL, "--policy", "flow:{root}/a_dir"], ["a_dir", "no checkpoint"]),
    ([*EVAL, "--steer", "{root}/steer_run"], ["--steer", "scripted"]),
    ([*EVAL, "--json", "{root}/sim.json"], ["sim.json", "haf-drake sim", "--force"]),
    ([*EVAL, "--json", "{root}/a_dir"], ["--json", "a_dir"]),
    ([*EVAL, "--json", "{root}/a_file/eval.json"], ["--json", "a_file"]),
    # --- steer
    ([*STEER, "--k", "0"], ["--k", "'0'"]),
    ([*STEER, "--episodes", "-1"], ["--episodes", "'-1'"]),
    ([*STEER, "--utd", "0"], ["--utd", "'0'"]),
    ([*STEER, "--bc-steps", "-1"], ["--bc-steps", "'-1'"]),
    ([*STEER, "--bc-holdout", "-1"], ["--bc-holdout", "'-1'"]),
    ([*STEER, "--refine-iters", "-1"], ["--refine-iters", "'-1'"]),
    ([*STEER, "--seed", "-1"], ["--seed", "'-1'"]),
    ([*STEER, "--duration", "0"], ["--duration", "'0'"]),
    ([*STEER, "--fill", "random"], ["--fill", "random"]),
    ([*STEER[:4], "ppo", *STEER[5:]], ["--method", "ppo"]),
    ([*STEER[:6], "dishes", *STEER[7:]], ["dishes"]),
    ([*STEER[:-1], "{root}/a_run"], ["--out", "training run"]),
    ([*STEER[:-1], "{root}/dataset"], ["--out", "dataset"]),
    ([*STEER[:-1], "{root}/a_file"], ["--out", "a_file"]),
    (STEER, ["ck_text/config.json"]),
    ([*STEER[:2], "{root}/nowhere", *STEER[3:]], ["nowhere"]),
    ([*STEER, "--json", "{root}/sim.json"], ["sim.json", "haf-drake sim"]),
    # --- figure7
    ([*FIGURE7, "--methods", "base,ppo"], ["--methods", "ppo", "haf-steer"]),
    ([*FIGURE7, "--seeds", "x"], ["--seeds", "'x'"]),
    ([*FIGURE7, "--seeds", "5-1"], ["--seeds", "5-1"]),
    ([*FIGURE7, "--tasks", "dishes"], ["dishes"]),
    ([*FIGURE7, "--episodes", "-1"], ["--episodes", "'-1'"]),
    ([*FIGURE7, "--bc-steps", "-2"], ["--bc-steps", "'-2'"]),
    ([*FIGURE7, "--utd", "0"], ["--utd", "'0'"]),
    ([*FIGURE7, "--duration", "0"], ["--duration", "'0'"]),
    ([*FIGURE7, "--workers", "0"], ["--workers", "'0'"]),
    (["figure7", "--vla", "act:{root}/ck_text", "--out", "{root}/g"], ["act:", "flow:RUN or haf:RUN"]),
    (["figure7", "--vla", "flow:{root}/nowhere", "--out", "{root}/g"], ["nowhere"]),
    (FIGURE7, ["ck_text/config.json"]),
    ([*FIGURE7[:-1], "{root}/a_file"], ["--out", "a_file"]),
    ([*FIGURE7[:-1], "{root}/dataset"], ["--out", "dataset"]),
    # --- demo
    (["demo", "--record", "{root}/a_dir"], ["--record", "a_dir"]),
    (["demo", "--record", "{root}/a_file/demo.html"], ["--record", "a_file"]),
    (["demo", "--seed", "-1"], ["--seed", "'-1'"]),
    (["demo", "--robot", "atlas"], ["--robot", "atlas"]),
    (["demo", "--record", "{root}/demo.html", "--json", "{root}/eval.json"], ["eval.json", "haf-drake eval"]),
    # --- pushes
    (["pushes", "--directions", "front,up"], ["--directions", "'up'", "front"]),
    (["pushes", "--directions", ","], ["--directions"]),
    (["pushes", "--push-duration", "-0.2"], ["--push-duration", "'-0.2'"]),
    (["pushes", "--push-duration", "0"], ["--push-duration", "'0'"]),
    (["pushes", "--resolution", "0"], ["--resolution", "'0'"]),
    (["pushes", "--max-force", "nan"], ["--max-force", "'nan'"]),
    (["pushes", "--json", "{root}/a_dir"], ["--json", "a_dir"]),
    # --- bench
    (["bench", "gpu"], ["gpu", "wbc"]),
    (["bench", "wbc", "--ticks", "0"], ["--ticks", "'0'"]),
    (["bench", "wbc", "--rounds", "0"], ["--rounds", "'0'"]),
    (["bench", "wbc", "--tsid-python", "{root}/nowhere"], ["--tsid-python", "nowhere"]),
    (["bench", "wbc", "--qp-solver", "cplex"], ["--qp-solver", "cplex"]),
    (["bench", "sim", "--duration", "-1"], ["--duration", "'-1'"]),
    (["bench", "vla", "--repeats", "0"], ["--repeats", "'0'"]),
    (["bench", "vla", "--config", "huge"], ["--config", "huge"]),
    (["bench", "steer", "--seed", "-1"], ["--seed", "'-1'"]),
    (["bench", "mpc", "--json", "{root}/sim.json"], ["sim.json", "haf-drake sim"]),
]


def _vision_checkpoint(path):
    """A valid tiny flow checkpoint without oracle numbers."""
    from haf_drake.sim.robots import load_robot_spec
    from policies import checkpoint as ckpt
    from policies.factory import build_policy
    from policies.layout import ActionLayout
    from policies.normalize import compute_stats
    from policies.synthetic import SyntheticChunkDataset

    layout = ActionLayout(load_robot_spec("talos").group_slices())
    model = build_policy("flow", layout, 38, "tiny", horizon=16, language="learned")
    stats = compute_stats(SyntheticChunkDataset(layout, 38, horizon=16, size=4))
    ckpt.save_checkpoint(path, model, stats, "talos", step=1)


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    """Artifacts of every kind, good and broken."""
    root = tmp_path_factory.mktemp("bad")
    (root / "a_file").write_text("not a folder\n")
    (root / "a_dir").mkdir()
    for name, text in {"ck_text": b"{garbage", "ck_binary": b"\xff\xfe\x00\x81", "ck_five": b"5",
                       "ck_fields": json.dumps({"format_version": 1}).encode(),
                       "ck_types": json.dumps({**_meta(), "state_dim": "38"}).encode(),
                       "ck_layout": json.dumps({**_meta(), "action_layout": {"groups": {"move": [3, 1]}}}).encode(),
                       }.items():
        (root / name).mkdir()
        (root / name / "config.json").write_bytes(text)
    for name, text in {"ds_binary": b"\xff\xfe", "ds_five": b"5",
                       "dataset": json.dumps({"haf_task": "toy_storage"}).encode()}.items():
        (root / name / "meta").mkdir(parents=True)
        (root / name / "meta" / "info.json").write_bytes(text)
    (root / "a_run" / "checkpoints").mkdir(parents=True)
    _vision_checkpoint(root / "ck_vision")
    (root / "steer_run").mkdir()
    (root / "steer_run" / "steer.json").write_text("{}")
    write_json(root / "sim.json", {"scenario": "stand", "fell": False}, kind="sim")
    write_json(root / "eval.json", {"average_score": 0.0}, kind="eval")
    (root / "garbage.json").write_bytes(b"\x00\x01binary")
    scenarios = {
        "until": "name: u\ncommands:\n  - {channel: head.pan, kind: ramp, t: 2.0, until: 1.0, value: 0.3}\n",
        "push": "name: p\npushes:\n  - {t: 1.0, duration: -0.2, force: [800, 0, 0]}\n",
        "robot": "name: r\nrobot: atlas\n",
        "broken": "name: [unclosed\n",
        "nan": "name: n\nduration: .nan\n",
    }
    for name, text in scenarios.items():
        (root / f"{name}.yaml").write_text(text)
    return root


def _meta() -> dict:
    return {"format_version": 1, "model_kind": "flow", "model_config": {"horizon": 100},
            "action_layout": {"groups": {"move": [0, 5]}}, "robot": "talos", "state_dim": 38, "sha256": {}}


@pytest.fixture
def no_work(monkeypatch):
    """Every entry point of real work trips the case."""
    def tripwire(*_a, **_k):
        raise AssertionError("work started before the bad input was refused")

    for target in ("haf_drake.sim.closed_loop.make_station", "haf_drake.tasks.rollout.run_task_episode",
                   "haf_drake.experiments.collect.run_map", "haf_drake.experiments.evaluate.run_map",
                   "policies.train.train", "haf_drake.experiments.figure7.run_cell",
                   "policies.steer.steering.build_offline_buffer", "haf_drake.bench.control.bench_wbc",
                   "haf_drake.bench.control.bench_sim", "haf_drake.bench.control.bench_mpc"):
        monkeypatch.setattr(target, tripwire)


def _ids():
    return [" ".join(a)[:60].replace("{root}/", "") or "(none)" for a, _ in CASES]


@pytest.mark.parametrize("argv, named", CASES, ids=_ids())
def test_bad_input_is_refused_by_name(argv, named, root, no_work, capsys):
    argv = [a.replace("{root}", str(root)) for a in argv]
    code = main(argv)
    err = capsys.readouterr().err
    assert code != 0, f"exit 0 for {argv}"
    assert "Traceback" not in err
    for part in named:
        assert part.replace("{root}", str(root)) in err, f"{part!r} not in: {err}"


def test_the_sweep_covers_every_subcommand():
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    assert set(sub.choices) == SUBCOMMANDS
    assert {a[0] for a, _ in CASES if a and a[0] in SUBCOMMANDS} == SUBCOMMANDS


def test_verbose_shows_the_traceback(root, capsys):
    assert main(["-v", *EVAL, "--policy", f"flow:{root}/ck_five"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" in err and "CheckpointError" in err and "haf-drake: error:" in err


def test_force_writes_over_another_kind(root):
    parse = build_parser().parse_args
    for argv in ([*COLLECT[:-1], f"{root}/a_run"], [*EVAL, "--json", f"{root}/sim.json"]):
        argv = [a.replace("{root}", str(root)) for a in argv]
        with pytest.raises(ValueError, match="--force"):
            argtypes.check_outputs(parse(argv))
        argtypes.check_outputs(parse([*argv, "--force"]))
    argtypes.check_outputs(parse([*EVAL, "--json", f"{root}/eval.json"]))          # the same kind: a rerun
    legacy = root / "legacy.json"                                                    # from before the stamp
    legacy.write_text(json.dumps({"average_score": 1.0}))
    argtypes.check_outputs(parse([*EVAL, "--json", str(legacy)]))


def test_valid_commands_parse_as_before(root):
    parse = build_parser().parse_args
    a = parse(["train", "--policy", "haf", "--data", "d1", "d2", "--out", "runs/x", "--oracle", "--image-size",
               "128", "--steps", "5", "--lr", "1e-4", "--threads", "1", "--grasp-focus", "4",
               "--stop-focus", "3"])
    assert (a.oracle, a.image_size, a.steps, a.lr, a.threads, a.data) == (True, 128, 5, 1e-4, 1, ["d1", "d2"])
    assert (a.grasp_focus, a.stop_focus) == (4.0, 3.0) and parse(["eval", "--samples", "8"]).samples == 8
    a = parse([*COLLECT, "--takeover", "flow:runs/x", "--switch-window", "4-16", "--noise", "0.04"])
    assert (a.takeover, a.switch_window, a.noise, a.episodes) == ("flow:runs/x", (4.0, 16.0), 0.04, 2)
    a = parse(["eval", "--tasks", "toy_storage,basket_transfer", "--seeds", "100-102,7", "--execute", "20",
               "--latency", "measured"])
    assert (a.tasks, a.seeds, a.execute, a.latency) == (["toy_storage", "basket_transfer"], [100, 101, 102, 7],
                                                         20, "measured")
    assert parse(["eval"]).seeds == list(range(10)) and parse(["eval", "--latency", "0.2"]).latency == 0.2
    a = parse(["sim", "--scenario", "stand_push", "--seeds", "0-2"])
    assert (a.scenario, a.seeds, a.robot) == ("stand_push", [0, 1, 2], None)
    assert parse(["figure7", "--vla", "flow:r"]).methods == ["base", "dsrl", "noise-bc", "haf-steer"]
    assert parse(["pushes"]).directions == ["front", "back", "left", "right"]


def test_scenario_robot_is_never_overridden(no_work):
    from haf_drake.sim.closed_loop import run_scenario
    from haf_drake.sim.scenario import Scenario

    with pytest.raises(ValueError, match="written for robot 'g1', not 'talos'"):
        run_scenario(Scenario(name="x", robot="g1"), robot="talos")
    with pytest.raises(ValueError, match="duration"):
        run_scenario(Scenario(name="x"), duration=-1.0)


def test_segments_and_pushes_refuse_meaningless_times():
    from controllers.robot_spec import SpecError
    from haf_drake.sim.scenario import Push, Segment

    with pytest.raises(SpecError, match="until"):
        Segment("head.pan", "ramp", t=2.0, until=1.0)
    with pytest.raises(SpecError, match="duration"):
        Push(t=1.0, duration=-0.2, force=(800.0, 0.0, 0.0))


@pytest.mark.parametrize("shape", [(1, 25), (5, 5), (25, 1), ()])
def test_a_command_of_another_shape_is_refused_not_flattened(shape):
    from controllers.command import CommandLayout, CommandSanitizer
    from haf_drake.sim.robots import load_robot_spec

    spec = load_robot_spec("talos")
    layout = CommandLayout.from_spec(spec, {c.joint: (-3.0, 3.0) for c in spec.channels if c.joint})
    sanitize = CommandSanitizer(layout)
    assert sanitize(layout.nominal).shape == (layout.dim,)
    with pytest.raises(ValueError, match=r"shape \(.*\), expected a flat vector"):
        sanitize(np.zeros(shape))


@pytest.mark.parametrize("k", [0, 17])
def test_spectral_codec_keeps_between_one_and_h_coefficients(k):
    from policies.steer.spectral import SpectralCodec

    with pytest.raises(ValueError, match="1 <= k <= H=16"):
        SpectralCodec(16, 25, k)


def test_export_writes_fp16_and_refuses_to_replace_other_folders(tmp_path, capsys):

    from haf_drake.sim.robots import load_robot_spec
    from policies import checkpoint as ckpt
    from policies.factory import build_policy
    from policies.layout import ActionLayout
    from policies.normalize import compute_stats
    from policies.synthetic import SyntheticChunkDataset

    layout = ActionLayout(load_robot_spec("talos").group_slices())
    model = build_policy("flow", layout, 38, "tiny", horizon=16)
    stats = compute_stats(SyntheticChunkDataset(layout, 38, horizon=16, size=4))
    ckpt.save_checkpoint(tmp_path / "run" / "checkpoints" / "step_00000002", model, stats, "talos", step=2)
    assert main(["export", str(tmp_path / "run"), str(tmp_path / "half"), "--json", str(tmp_path / "e.json")]) == 0
    assert ckpt.read_meta(tmp_path / "half")["extra"]["weights_dtype"] == "float16"
    assert ckpt.load(tmp_path / "half").model.kind == "flow"
    keep = tmp_path / "results"
    keep.mkdir()
    (keep / "table.json").write_text("{}")
    assert main(["export", str(tmp_path / "run"), str(keep)]) == 2
    assert "not a checkpoint" in capsys.readouterr().err and (keep / "table.json").exists()
    assert main(["export", str(tmp_path / "run"), str(tmp_path / "half")]) == 0      # over a checkpoint: fine
