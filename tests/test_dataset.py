"""LeRobot v3 writer (policies.lerobot) and torch reader (policies.demo_dataset)."""

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from policies.demo_dataset import DemoDataset
from policies.lerobot import DatasetError, DatasetMismatch, LeRobotWriter, tasks_table, validate_dataset, write_parquet
from policies.normalize import compute_stats

FPS, H, W = 20, 64, 64
STATE, ACTION = ["s0", "s1", "s2"], ["a0", "a1"]
POSES = "observation.privileged.object_poses"
LENGTHS = (12, 7, 9)


def writer(root, **over):
    kw = dict(fps=FPS, robot="talos", task="pick_place", state_names=STATE, action_names=ACTION,
              image_shape=(H, W, 3), extra_features={POSES: ["x", "y", "z"]}) | over
    return LeRobotWriter(root, **kw)


def episode(ep: int, t: int) -> dict:
    """Smooth moving gradients (compress well) and reproducible vectors."""
    rng = np.random.default_rng(ep)
    yy, xx = np.mgrid[:H, :W]
    frames = np.stack([np.stack([xx * 3 + 4 * k, yy * 3, np.full_like(xx, 60 * ep + 40)], -1)
                       for k in range(t)]).clip(0, 255).astype(np.uint8)
    return {"frames": frames, "state": rng.normal(size=(t, 3)), "action": rng.normal(size=(t, 2)),
            "instruction": f"put object {ep % 2} in the box", "seed": 100 + ep,
            "score": 25.0 * ep, "milestones": [True, ep > 0], "success": ep == 2,
            "extras": {POSES: rng.normal(size=(t, 3))}, "info": {"ep": ep}}


def add(w, ep, t):
    e = episode(ep, t)
    return w.add_episode(e.pop("frames"), e.pop("state"), e.pop("action"), e.pop("instruction"),
                         **e)


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    root = tmp_path_factory.mktemp("demos")
    w = writer(root)
    assert [add(w, i, t) for i, t in enumerate(LENGTHS)] == [0, 1, 2]
    return root


def test_layout_and_meta(root):
    info = json.loads((root / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["haf_task"] == "pick_place"
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (3, 28, 2)
    vid = info["features"]["observation.images.head"]
    assert vid["dtype"] == "video" and vid["shape"] == [H, W, 3]
    assert vid["info"]["video.codec"] in ("h264", "mpeg4")
    assert info["features"][POSES]["names"] == ["x", "y", "z"]
    rows = pq.read_table(root / "meta/episodes/chunk-000/file-002.parquet").to_pylist()
    assert rows[0]["dataset_from_index"] == 19 and rows[0]["seed"] == 102 and rows[0]["success"]
    assert json.loads(rows[0]["info"]) == {"ep": 2}
    tasks_file = pq.read_table(root / "meta/tasks.parquet")
    assert json.loads(tasks_file.schema.metadata[b"pandas"])["index_columns"] == ["task"]
    tasks = tasks_file.to_pylist()
    assert [t["task"] for t in tasks] == ["put object 0 in the box", "put object 1 in the box"]
    summary = validate_dataset(root)
    assert (summary["episodes"], summary["frames"], summary["fps"]) == (3, 28, FPS)
    assert summary["image_shape"] == (H, W, 3) and summary["state_dim"] == 3


def test_stats_match_numpy(root):
    state = np.concatenate([episode(i, t)["state"] for i, t in enumerate(LENGTHS)])
    stats = json.loads((root / "meta/stats.json").read_text())
    np.testing.assert_allclose(stats["observation.state"]["mean"], state.mean(0), atol=1e-6)
    np.testing.assert_allclose(stats["observation.state"]["std"], state.std(0), atol=1e-6)
    assert stats["observation.state"]["count"] == [28]
    img = np.asarray(stats["observation.images.head"]["mean"])
    assert img.shape == (3, 1, 1) and 0 <= img.min() and img.max() <= 1
    ds = DemoDataset(root, horizon=5)
    np.testing.assert_allclose(ds.stats["action"]["mean"],
                               np.asarray(stats["action"]["mean"]), atol=1e-12)


def test_reader_items_and_padding(root):
    ds = DemoDataset(root, horizon=5)
    assert len(ds) == 28 and (ds.fps, ds.state_dim, ds.action_dim) == (FPS, 3, 2)
    assert ds.image_shape == (H, W, 3)
    assert [e["seed"] for e in ds.episodes] == [100, 101, 102]
    assert ds.episodes[1]["score"] == 25.0 and ds.episodes[2]["info"] == {"ep": 2}
    ref = episode(1, 7)
    item = ds[12 + 4]                      # episode 1, frame 4 of 7
    assert (item["episode_index"], item["frame_index"]) == (1, 4)
    assert item["instruction"] == ref["instruction"]
    assert item["state"].dtype == np.float32 and item["actions"].shape == (5, 2)
    np.testing.assert_allclose(item["state"], ref["state"][4], rtol=1e-6)
    np.testing.assert_array_equal(item["action_mask"], [True, True, True, False, False])
    np.testing.assert_allclose(item["actions"][:3], ref["action"][4:], rtol=1e-6)
    np.testing.assert_allclose(item["actions"][3:], np.repeat(ref["action"][-1:], 2, 0), rtol=1e-6)
    assert item["image"].dtype == np.uint8 and item["image"].shape == (H, W, 3)
    err = np.abs(item["image"].astype(float) - ref["frames"][4]).mean()
    assert err < 10, err
    arrays = ds.episode_arrays(1)
    assert arrays["frames"].shape == (7, H, W, 3)
    assert ds.decoded_bytes == sum(ds.frames(e).nbytes for e in range(3))   # what a whole-data cache holds
    np.testing.assert_allclose(arrays[POSES], ref["extras"][POSES], rtol=1e-6)
    np.testing.assert_allclose(arrays["timestamp"], np.arange(7) / FPS, rtol=1e-6)


def test_normalizer_matches_compute_stats(root):
    ds = DemoDataset(root, horizon=5)
    fast, slow = ds.compute_normalizer(), compute_stats(ds)
    for key in ("state", "actions"):
        a, b = fast.stats[key], slow.stats[key]
        np.testing.assert_allclose(a.mean, b.mean, atol=1e-9)
        np.testing.assert_allclose(a.std, b.std, atol=1e-9)
        span = b.q99 - b.q01
        np.testing.assert_allclose(a.q01, b.q01, atol=0.1 * span.max())
        np.testing.assert_allclose(a.q99, b.q99, atol=0.1 * span.max())
    sub = [0, 5, 13, 27]
    part = ds.compute_normalizer(sub).stats["actions"]
    valid = np.concatenate([ds[i]["actions"][ds[i]["action_mask"]] for i in sub])
    np.testing.assert_allclose(part.mean, valid.astype(float).mean(0), atol=1e-9)


def test_resume_and_orphan_cleanup(tmp_path):
    w = writer(tmp_path)
    add(w, 0, 6)
    add(w, 1, 5)
    # simulated crash while writing episode 2: its video and data exist, its meta row does not
    for name in ("data/chunk-000/file-002.parquet",
                 "videos/observation.images.head/chunk-000/file-002.mp4",
                 "meta/info.json.tmp"):
        (tmp_path / name).write_bytes(b"partial")
    tasks = {"put object 0 in the box": 0, "put object 1 in the box": 1, "unfinished": 2}
    write_parquet(tmp_path / "meta/tasks.parquet", tasks_table(tasks))
    w2 = writer(tmp_path)
    assert w2.finished_seeds() == {100, 101} and w2.num_episodes == 2
    assert not (tmp_path / "data/chunk-000/file-002.parquet").exists()
    assert not (tmp_path / "videos/observation.images.head/chunk-000/file-002.mp4").exists()
    assert not (tmp_path / "meta/info.json.tmp").exists()
    assert json.loads((tmp_path / "meta/info.json").read_text())["total_tasks"] == 2
    assert add(w2, 2, 4) == 2
    assert validate_dataset(tmp_path)["frames"] == 15
    assert len(DemoDataset(tmp_path, horizon=3)) == 15


def test_mismatch_refused(root):
    with pytest.raises(DatasetMismatch, match="haf_task 'pick_place'.*'walk_to'"):
        writer(root, task="walk_to")
    with pytest.raises(ValueError, match="fps"):
        writer(root, fps=10)
    with pytest.raises(DatasetMismatch, match="state names"):
        writer(root, state_names=["q0", "q1", "q2"])


def test_corrupt_and_missing_files(tmp_path):
    w = writer(tmp_path)
    add(w, 0, 4)
    (tmp_path / "data/chunk-000/file-000.parquet").unlink()
    with pytest.raises(DatasetError, match="missing file"):
        validate_dataset(tmp_path)
    (tmp_path / "meta/info.json").write_text("{not json")
    with pytest.raises(DatasetError, match="info.json"):
        writer(tmp_path)


def test_roots_must_agree(root, tmp_path):
    other = writer(tmp_path, fps=10)
    add(other, 0, 4)
    with pytest.raises(ValueError, match="fps"):
        DemoDataset([root, tmp_path])
    both = DemoDataset([root, root], horizon=2)
    assert len(both) == 56 and both.stats["observation.state"]["count"][0] == 56


def test_bad_episode_rejected(tmp_path):
    w = writer(tmp_path)
    e = episode(0, 4)
    with pytest.raises(ValueError, match="action"):
        w.add_episode(e["frames"], e["state"], e["action"][:3], "x", seed=0, score=0,
                      milestones=[], success=False, extras=e["extras"])
    with pytest.raises(ValueError, match="missing"):
        w.add_episode(e["frames"], e["state"], e["action"], "x", seed=0, score=0,
                      milestones=[], success=False)
    with pytest.raises(ValueError, match="even"):
        writer(tmp_path / "odd", image_shape=(63, 64, 3))
    assert w.num_episodes == 0


def test_skipped_channels_are_masked_in_their_episodes_only(root):
    ds = DemoDataset(root, horizon=5)
    assert "channel_mask" not in ds[0]
    ds.skip_channels([1], ["a0"])
    assert ds[12 + 4]["channel_mask"].tolist() == [False, True]      # episode 1
    assert ds[0]["channel_mask"].tolist() == [True, True]
    with pytest.raises(ValueError, match="a0"):
        ds.skip_channels([0], ["vx"])


def test_skip_noisy_stops_masks_base_motion_of_stance_noise_episodes(tmp_path):
    from haf_drake.cli import BASE_MOTION, _skip_noisy_stops

    names = list(BASE_MOTION) + ["pelvis_height"]
    w = writer(tmp_path / "noisy", action_names=names)
    infos = ({"stance_noise": 0.0}, {"stance_noise": 0.12}, {"stance_noise": 0.12, "restep": True})
    for ep, info in enumerate(infos):
        e = episode(ep, 6) | {"action": np.zeros((6, len(names))), "info": info}
        w.add_episode(e.pop("frames"), e.pop("state"), e.pop("action"), e.pop("instruction"), **e)
    ds = DemoDataset(tmp_path / "noisy", horizon=3)
    assert _skip_noisy_stops(ds) == [1]
    assert ds[6]["channel_mask"].tolist() == [False] * 4 + [True]      # episode 1: only the squat trains
    assert ds[0]["channel_mask"].all() and ds[12]["channel_mask"].all()   # a restep's step on is taught
    clean = writer(tmp_path / "clean")
    add(clean, 0, 4)
    with pytest.raises(ValueError, match="stance-noise"):
        _skip_noisy_stops(DemoDataset(tmp_path / "clean", horizon=3))


def test_aux_features_ride_along_as_a_target_the_state_does_not_hold(root):
    ds = DemoDataset(root, horizon=4, aux_features=(POSES,))
    assert "aux" not in DemoDataset(root, horizon=4)[0] and ds.state_dim == 3        # the state stays proprio
    ref = episode(1, LENGTHS[1])["extras"][POSES]
    np.testing.assert_allclose(ds[LENGTHS[0] + 5]["aux"], ref[5], rtol=1e-6)        # episode 1, frame 5
    np.testing.assert_allclose(ds.aux_values([LENGTHS[0] + 5, 0])[0], ref[5], rtol=1e-6)
    with pytest.raises(ValueError, match="no float feature 'observation.nothing' \\(aux_features\\)"):
        DemoDataset(root, horizon=4, aux_features=("observation.nothing",))
    with pytest.raises(ValueError, match="without aux_features"):
        DemoDataset(root, horizon=4).aux_values([0])
