"""Demonstration collection: a real (short) rollout written as LeRobot v3, read back, resumed."""

from __future__ import annotations

import json

import numpy as np
import pytest

from haf_drake.experiments.collect import collect
from policies.demo_dataset import DemoDataset
from policies.lerobot import DatasetMismatch, validate_dataset


def test_collect_read_back_resume_and_refuse(tmp_path, capsys):
    out = tmp_path / "toys"
    first = collect("toy_storage", 1, out, keep_failed=True, duration=1.0, progress=False)
    assert first["kept"] == 1 and first["attempted"] == 1
    summary = validate_dataset(out)
    assert summary["episodes"] == 1 and summary["fps"] == 20 and summary["frames"] == 20

    ds = DemoDataset(out, horizon=100)
    assert len(ds) == 20 and ds.fps == 20
    item = ds[5]
    assert item["image"].shape == (96, 128, 3) and item["image"].dtype == np.uint8
    assert item["image"].std() > 5                                    # a rendered scene, not a blank
    assert item["state"].shape == (ds.state_dim,) and ds.state_dim == 32 + 6
    assert item["actions"].shape == (100, 25) and item["action_mask"].sum() == 15
    assert item["instruction"] in ("put the toy in the storage box",
                                   "pick up the pink toy and drop it into the box on your right",
                                   "tidy the toy away into the storage box")
    ep = ds.episode_arrays(0)
    poses = ep["observation.privileged.object_poses"]                # the pelvis, then the toy
    assert poses.shape == (20, 14) and np.all(np.abs(poses[:, 2] - 1.02) < 0.05)  # the pelvis stands
    assert np.all(np.abs(poses[:, 9] - 0.5) < 0.02)                   # the toy rests on the low table
    # Oracle perception: the toy ahead, the storage box behind on the right, both below the pelvis.
    oracle = ep["observation.privileged.oracle"]
    assert oracle.shape == (20, 6)
    assert np.all((oracle[:, 0] > 0.6) & (oracle[:, 0] < 0.9) & (np.abs(oracle[:, 1]) < 0.3) & (oracle[:, 2] < -0.3))
    assert np.all((oracle[:, 4] < -1.0) & (oracle[:, 5] < -0.3))

    # Resume: the finished seed is not rolled out again; one more is added.
    second = collect("toy_storage", 2, out, keep_failed=True, duration=1.0, progress=False)
    assert second["kept"] == 2 and second["attempted"] == 2
    attempts = [json.loads(l) for l in (out / "meta" / "haf_attempts.jsonl").read_text().splitlines()]
    assert [a["seed"] for a in attempts] == [0, 1]

    # A folder of another task is refused, and nothing in it is touched.
    with pytest.raises(DatasetMismatch, match="haf_task"):
        collect("box_transfer", 1, out, keep_failed=True, duration=1.0, progress=False)
    assert validate_dataset(out)["episodes"] == 2

    from haf_drake.cli import main

    assert main(["dataset", str(out), "--json", str(tmp_path / "ds.json")]) == 0
    summary = json.loads((tmp_path / "ds.json").read_text())["datasets"][0]
    assert summary["episodes"] == 2 and summary["actions"] == [100, 25] and summary["fps"] == 20

    # Training reads the same folders; a checkpoint comes out, and resumes.
    run = tmp_path / "run"
    args = ["train", "--policy", "flow", "--data", str(out), "--out", str(run), "--steps", "3",
            "--batch-size", "4", "--json", str(tmp_path / "train.json")]
    assert main(args) == 0
    trained = json.loads((tmp_path / "train.json").read_text())
    assert trained["step"] == 3 and [h["step"] for h in trained["curve"] if "loss" in h][-1] == 3
    assert any(run.rglob("*.safetensors"))
    assert main(args[:-4] + ["--steps", "4", "--batch-size", "4"]) == 0    # resumes from step 3

    # `probe` scores a checkpoint open loop on the episode its run held out, as training did.
    assert main(["probe", str(run), "--data", str(out), "--json", str(tmp_path / "probe.json")]) == 0
    probed = json.loads((tmp_path / "probe.json").read_text())
    assert probed["step"] in (1, 2, 3, 4) and len(probed["held_out"]) == 1 and probed["decision_points"] >= 1
    assert probed["held_out"][0]["episode_index"] in (0, 1) and probed["hand_position_error_m"] >= 0

    # The oracle-perception variant reads the privileged target and goal as 6 more state entries.
    oracle_run = tmp_path / "oracle"
    assert main(["train", "--policy", "flow", "--oracle", "--data", str(out), "--out", str(oracle_run),
                 "--steps", "2", "--batch-size", "4"]) == 0
    from policies import checkpoint as ckpt

    meta = ckpt.read_meta(oracle_run)
    assert meta["state_dim"] == 44 and ckpt.state_features(meta) == {
        "observation.state": 38, "observation.privileged.oracle": 6}
    # A vision base fine-tuned with --oracle reads them as new tokens, in the base's units for the rest.
    widened = tmp_path / "widened"
    assert main(["train", "--policy", "flow", "--oracle", "--init", str(run), "--data", str(out),
                 "--out", str(widened), "--steps", "1", "--batch-size", "4"]) == 0
    meta = ckpt.read_meta(widened)
    assert meta["state_dim"] == 44 and ckpt.state_features(meta)["observation.privileged.oracle"] == 6
    base_state, wide_state = ckpt.load(run).normalizer.stats["state"], ckpt.load(widened).normalizer.stats["state"]
    assert wide_state.dim == 44 and np.array_equal(wide_state.mean[:38], base_state.mean[:38])
    # A vision model fine-tuned with a perception head that learns the oracle numbers, which it never reads.
    seeing = tmp_path / "seeing"
    assert main(["train", "--policy", "flow", "--aux-oracle", "0.5", "--init", str(run), "--data", str(out),
                 "--out", str(seeing), "--steps", "2", "--batch-size", "4",
                 "--json", str(tmp_path / "seeing.json")]) == 0
    meta, seen = ckpt.read_meta(seeing), ckpt.load(seeing).model
    assert meta["state_dim"] == 38 and (seen.config.aux_dims, seen.config.aux_weight) == (6, 0.5)
    np.testing.assert_allclose(seen.aux_head.mean.numpy(), oracle.mean(0), atol=0.3)     # its standardization
    curve = json.loads((tmp_path / "seeing.json").read_text())["curve"]
    assert any("aux_rms" in h for h in curve) and any("val_aux_rms" in h for h in curve)   # metres, both
    capsys.readouterr()
    assert main(["train", "--policy", "flow", "--init", str(oracle_run), "--data", str(out),   # an oracle base
                 "--out", str(tmp_path / "mixed"), "--steps", "1", "--batch-size", "4"]) == 2  # needs --oracle
    assert "an oracle base needs it" in capsys.readouterr().err

    # Hand space: the arms' joint targets plus their gripper poses, 43 channels; not from a joint base.
    hand_run = tmp_path / "hand"
    assert main(["train", "--policy", "flow", "--arm-space", "hand", "--data", str(out), "--out", str(hand_run),
                 "--steps", "2", "--batch-size", "4", "--loss-weight", "move=4", "--source-weight", f"{out.name}=2",
                 "--json", str(tmp_path / "hand.json")]) == 0
    assert json.loads((tmp_path / "hand.json").read_text())["loss_weights"] == {"move": 4.0}
    assert ckpt.read_meta(hand_run)["extra"]["train_config"]["group_weights"] == [["move", 4.0]]
    assert ckpt.read_meta(hand_run)["extra"]["train_config"]["source_weights"] == [[out.name, 2.0]]
    capsys.readouterr()
    assert main(["train", "--policy", "flow", "--arm-space", "hand", "--data", str(out), "--out",
                 str(tmp_path / "typo_group"), "--steps", "1", "--batch-size", "4", "--loss-weight", "base=4"]) == 2
    assert "unknown action group 'base'" in capsys.readouterr().err and not (tmp_path / "typo_group").exists()
    meta = ckpt.read_meta(hand_run)
    assert ckpt.arm_space(meta) == "hand" and ckpt.load(hand_run).layout.dim == 43
    assert ckpt.arm_space(ckpt.read_meta(run)) == "joint"
    capsys.readouterr()
    assert main(["train", "--policy", "flow", "--arm-space", "hand", "--init", str(run), "--data", str(out),
                 "--out", str(tmp_path / "mixed_arms"), "--steps", "1", "--batch-size", "4"]) == 2
    assert "arm space 'joint'" in capsys.readouterr().err
    # Goal space: the base's velocity channels become the stance offset; from a velocity base the
    # weights and the other channels' statistics are kept (those three take the data's:
    # test_base_goal.py).
    goal_run = tmp_path / "goal"
    assert main(["train", "--policy", "flow", "--base-space", "goal", "--continuous-state", "--init", str(run),
                 "--data", str(out), "--out", str(goal_run), "--steps", "1", "--batch-size", "4"]) == 0
    goal_ckpt, base_ckpt = ckpt.load(goal_run), ckpt.load(run)
    assert goal_ckpt.model.config.state_continuous and not base_ckpt.model.config.state_continuous
    assert main(["train", "--policy", "flow", "--image-keypoints", "2", "--init", str(goal_run), "--base-space",
                 "goal", "--data", str(out), "--out", str(tmp_path / "keypoints"), "--steps", "1",
                 "--batch-size", "4"]) == 0                                       # added to a trained model
    assert ckpt.load(tmp_path / "keypoints").model.config.image_keypoints == 2
    assert main(["train", "--policy", "flow", "--time-distribution", "beta", "--init", str(goal_run), "--base-space",
                 "goal", "--data", str(out), "--out", str(tmp_path / "beta"), "--steps", "1",
                 "--batch-size", "4"]) == 0                                       # flow times toward the noise
    assert ckpt.load(tmp_path / "beta").model.config.time_distribution == "beta"
    assert goal_ckpt.model.config.time_distribution == "uniform"
    assert ckpt.base_space(goal_ckpt.meta) == "goal" and ckpt.base_space(base_ckpt.meta) == "velocity"
    assert goal_ckpt.meta["channel_names"]["actions"][:5] == ["goal_x", "goal_y", "goal_yaw", "pelvis_height", "walk"]
    g, b = goal_ckpt.normalizer.stats["actions"], base_ckpt.normalizer.stats["actions"]
    assert np.array_equal(g.mean[3:], b.mean[3:]) and np.array_equal(g.std[3:], b.std[3:])
    # State entries hidden from the model ride in its statistics; an unknown one is named.
    blind_run = tmp_path / "novel"
    assert main(["train", "--policy", "flow", "--base-space", "goal", "--ignore-state", "base_vx,base_vy",
                 "--continuous-state", "--image-keypoints", "2", "--data", str(out), "--out", str(blind_run),
                 "--steps", "1", "--batch-size", "4"]) == 0
    built = ckpt.load(blind_run).model.config                                    # a new model built with both
    assert built.state_continuous and built.image_keypoints == 2
    names = ckpt.read_meta(blind_run)["channel_names"]["state"]
    assert [names[i] for i in ckpt.load(blind_run).normalizer.unseen("state")] == ["base_vx", "base_vy"]
    capsys.readouterr()
    assert main(["train", "--policy", "flow", "--ignore-state", "base_vz", "--data", str(out),
                 "--out", str(tmp_path / "typo"), "--steps", "1", "--batch-size", "4"]) == 2
    assert "unknown state entries ['base_vz']" in capsys.readouterr().err
    assert main(["steer", "--vla", str(hand_run), "--method", "haf-steer", "--task", "toy_storage",
                 "--out", str(tmp_path / "steer_hand")]) == 2                     # not steerable yet
    assert "cannot be steered yet" in capsys.readouterr().err and not (tmp_path / "steer_hand").exists()


def test_failed_episodes_are_dropped_by_default(tmp_path):
    out = tmp_path / "strict"
    summary = collect("basket_transfer", 1, out, duration=0.5, progress=False, max_attempts_factor=1.0)
    assert summary["kept"] == 0 and summary["attempted"] == 1


def test_evaluation_resumes_from_finished_rollouts(tmp_path):
    """`eval --json P` picks up P.partial.jsonl: finished seeds are not rolled out again."""
    from haf_drake.cli import main

    row = {"task": "toy_storage", "seed": 0, "ood": False, "policy": "scripted", "steer": None, "latency": "none",
           "score": 100.0, "milestones": [True, True, True], "fell": False, "duration_s": 30.0}
    out = tmp_path / "eval.json"
    out.with_suffix(".partial.jsonl").write_text(json.dumps(row) + "\n")
    assert main(["eval", "--tasks", "toy_storage", "--seeds", "0-0", "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["tasks"]["toy_storage"]["score"] == 100.0 and result["rollouts"] == [row]
    assert not out.with_suffix(".partial.jsonl").exists()


def test_gaze_noise_is_recorded_per_episode_and_never_mixed_into_a_folder(tmp_path):
    out = tmp_path / "look"
    collect("toy_storage", 1, out, gaze_noise=0.12, keep_failed=True, duration=0.3, progress=False)
    (episode,) = DemoDataset(out, horizon=10).episodes
    assert episode["info"]["gaze_noise"] == 0.12
    with pytest.raises(ValueError, match="gaze_noise=0.12"):
        collect("toy_storage", 2, out, keep_failed=True, duration=0.3, progress=False)
    with pytest.raises(ValueError, match="gaze noise"):
        collect("toy_storage", 1, tmp_path / "t", gaze_noise=0.1, takeover="scripted", progress=False)


def test_collection_skips_the_evaluation_seeds(tmp_path):
    from haf_drake.experiments.collect import EVAL_SEEDS

    out = tmp_path / "near_eval"
    summary = collect("toy_storage", 2, out, keep_failed=True, duration=0.3, progress=False, first_seed=99)
    seeds = [json.loads(line)["seed"] for line in (out / "meta" / "haf_attempts.jsonl").read_text().splitlines()]
    assert summary["kept"] == 2 and seeds == [99, 200]
    assert not set(seeds) & set(EVAL_SEEDS)


def test_a_dataset_missing_its_frames_is_refused_and_regenerated_from_its_meta(tmp_path, capsys):
    """`regenerate` rolls each kept episode out again from meta/ alone (seed, noise, limit) and
    compares it with its recorded statistics; a collection resumed onto missing files is refused."""
    import shutil

    from haf_drake.cli import main
    from policies.lerobot import DatasetError

    src, out = tmp_path / "src", tmp_path / "rebuilt"
    collect("toy_storage", 2, src, keep_failed=True, duration=0.5, noise=0.02, first_seed=3, progress=False)
    shutil.rmtree(src / "data")                                       # the frames lost, the meta kept
    with pytest.raises(DatasetError, match="regenerate"):
        collect("toy_storage", 3, src, keep_failed=True, duration=0.5, progress=False)
    with pytest.raises(DatasetError, match="missing file"):
        validate_dataset(src)

    assert main(["regenerate", str(src), "--out", str(out), "--json", str(tmp_path / "r.json")]) == 0
    summary = json.loads((tmp_path / "r.json").read_text())
    assert summary["regenerated"] == summary["same_length"] == 2 and summary["lost"] == []
    assert summary["max_action_mean_diff"] < 1e-5 and summary["max_state_mean_diff"] < 1e-5
    assert validate_dataset(out)["episodes"] == 2
    rows = [json.loads(line) for line in (out / "meta" / "haf_regenerated.jsonl").read_text().splitlines()]
    assert [r["seed"] for r in rows] == [3, 4] and all(r["new_length"] == r["length"] == 10 for r in rows)
    again = DemoDataset(out, horizon=10).episode_arrays(1)
    assert again["action"].shape == (10, 25)
    assert main(["regenerate", str(src), "--out", str(out)]) == 0    # resumed: nothing left to roll out
    capsys.readouterr()
    assert main(["regenerate", str(src), "--out", str(src)]) == 2 and "another folder" in capsys.readouterr().err


def test_git_keeps_the_frames_of_committed_datasets():
    """The frames of a committed dataset (data/*.parquet) are not ignored: they were, by a
    top-level `data/` pattern, and every clone lost them."""
    import shutil
    import subprocess
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    if shutil.which("git") is None or not (repo / ".git").exists():
        pytest.skip("not a git checkout")
    for path in ("datasets/any/data/chunk-000/file-000.parquet", "datasets/any/meta/info.json",
                 "datasets/any/videos/observation.images.head/chunk-000/file-000.mp4"):
        ignored = subprocess.run(["git", "check-ignore", "-q", path], cwd=repo).returncode == 0
        assert not ignored, f"git ignores {path}"


def test_every_committed_dataset_is_whole():
    """Each dataset under datasets/ validates (meta, frames and video of every episode), and
    holds no evaluation seed."""
    from pathlib import Path

    from haf_drake.experiments.collect import EVAL_SEEDS
    from policies.lerobot import episode_rows

    root = Path(__file__).resolve().parents[1] / "datasets"
    folders = sorted(p.parent.parent for p in root.glob("*/meta/info.json"))
    if not folders:
        pytest.skip("no committed datasets")
    for folder in folders:
        validate_dataset(folder)
        assert not {int(r["seed"]) for r in episode_rows(folder)} & set(EVAL_SEEDS), folder
