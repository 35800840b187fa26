"""Closed-loop simulation: Talos free floating in Drake, held up only by contact and the QP."""

import base64
import json
import re

import numpy as np
import pytest

from haf_drake.cli import main
from haf_drake.sim.closed_loop import run_scenario
from haf_drake.sim.robots import ROBOTS
from haf_drake.sim.scenario import Push, Scenario
from haf_drake.sim.sources import ScriptedCommandSource
from haf_drake.sim.station import StationConfig, initial_state, make_station, simulate, with_command_source


def test_stands_five_seconds_without_falling():
    results, run = run_scenario("stand", duration=5.0)
    assert not results.fell
    assert results.qp["failures"] == 0
    assert results.foot_slip_max_m < 1e-3
    assert abs(results.sim_time_s - 5.0) < 1e-9
    row = results.to_json()                      # the record --json writes: no recording asked, none named
    assert row["scenario"] == "stand" and row["fell"] is False and "record" not in row and row["stood_still_s"] > 4
    # Held up only by contact: no weld, the base is a floating body in the plant.
    plant = run.station.handles.plant
    assert plant.GetBodyByName("base_link").is_floating_base_body()


def test_survives_a_push_front_and_side():
    scenario = Scenario(name="push_test", duration=4.0, pushes=(
        Push(t=1.0, duration=0.2, force=(60.0, 0.0, 0.0)), Push(t=2.5, duration=0.2, force=(0.0, 60.0, 0.0))))
    results, run = run_scenario(scenario)
    assert not results.fell
    traj = run.trajectory
    # The push really reached the plant: the pelvis is knocked forward, then sideways, and recovers.
    t, v = traj["t"], traj["v"]
    quiet = (t > 0.5) & (t < 1.0)
    front, side = (t >= 1.0) & (t < 1.4), (t >= 2.5) & (t < 2.9)
    assert v[front, 0].max() > 5 * np.abs(v[quiet, 0]).max() + 0.01
    assert v[side, 1].max() > 5 * np.abs(v[quiet, 1]).max() + 0.01
    assert np.abs(v[t > 3.8, :3]).max() < 0.02


def test_a_fall_is_detected_and_ends_the_episode():
    scenario = Scenario(name="shove", duration=4.0, pushes=(Push(t=0.5, duration=0.5, force=(900.0, 0.0, 0.0)),))
    results, _ = run_scenario(scenario)
    assert results.fell
    assert results.sim_time_s < 4.0


def test_nan_and_out_of_range_commands_never_reach_the_plant():
    def hostile(layout):
        def script(t):
            cmd = layout.nominal.copy()
            if 0.5 <= t < 1.0:
                cmd[layout.index("pan")] = np.nan
                cmd[layout.index("yaw_rate")] = np.inf
            if t >= 1.0:
                cmd[layout.index("left_4")] = 10.0      # far beyond the elbow limit
                cmd[layout.index("pelvis_height")] = -5.0
            return cmd
        return ScriptedCommandSource(script, layout.dim)

    station = make_station(StationConfig(robot="talos"))
    diagram = with_command_source(station, hostile(station.layout))
    info = simulate(diagram, station, initial_state(station.handles, 0), 2.0)
    assert not info["fell"]
    sanitize = station.controller.sanitize
    assert sanitize.nonfinite_events > 0 and sanitize.clamp_events > 0
    ctx = info["context"]
    log = station.state_log.FindLog(ctx).data()
    assert np.all(np.isfinite(log))
    robot = station.handles.robot
    q, _ = station.handles.state_map.drake_to_pin(log[:, -1])
    elbow = robot.joint_index["arm_left_4_joint"]
    assert robot.q_min[elbow] - 0.02 <= q[7 + elbow] <= robot.q_max[elbow] + 0.02


def test_record_writes_a_replay_holding_the_robot(tmp_path):
    out = tmp_path / "replay.html"
    results, _ = run_scenario("stand", duration=0.5, record=out)
    html = out.read_text()
    # The replay embeds Meshcat commands as base64 msgpack: decode them and look for the robot.
    payload = b"".join(base64.b64decode(m) for m in re.findall(r"base64,([A-Za-z0-9+/=]+)\"", html))
    assert len(payload) > 1_000_000                              # the meshes are embedded
    for link in ("talos/leg_left_6_link", "talos/torso_2_link", "talos/head_2_link", "talos/arm_right_7_link"):
        assert link.encode() in payload
    assert b"set_animation" in payload


def test_head_camera_renders_the_scene():
    from haf_drake.sim.camera import rgb_array

    station = make_station(StationConfig(robot="talos", camera=True))
    layout = station.layout
    diagram = with_command_source(station, ScriptedCommandSource(lambda t: layout.nominal, layout.dim))
    info = simulate(diagram, station, initial_state(station.handles, 0), 0.05)
    image = rgb_array(station.camera, info["context"])
    spec = station.handles.robot.spec
    assert image.shape == (spec.camera.height, spec.camera.width, 3)
    assert image.std() > 5.0                                   # not a blank frame


def test_cli_sim_writes_json(tmp_path, capsys):
    out = tmp_path / "stand.json"
    assert main(["sim", "--scenario", "stand", "--duration", "0.5", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    for key in ("fell", "sim_time_s", "wall_time_s", "rtf", "qp", "tracking_rms", "foot_slip_max_m"):
        assert key in data
    assert set(data["qp"]) >= {"ticks", "median_us", "p99_us", "failures"}
    assert set(data["tracking_rms"]) >= {"head", "waist", "arms", "pelvis_height"}
    assert "fell" in capsys.readouterr().out


@pytest.mark.parametrize("robot_name", sorted(ROBOTS))
def test_tracking_error_is_measured_against_the_clamped_command(robot_name):
    """An out-of-range arm command is clamped by the controller; the tracking RMS compares the
    joints with what was tracked (a few tenths of a radian here), not with 1e30. A robot
    without head channels has no head error."""
    from types import SimpleNamespace

    from controllers.command import CommandLayout
    from haf_drake.sim.metrics import tracking_metrics
    from haf_drake.sim.robots import controller_model, load_robot_spec

    robot = controller_model(load_robot_spec(robot_name))
    layout = CommandLayout.for_robot(robot)
    n = 5
    command = np.tile(layout.nominal, (n, 1))
    command[:, layout.index("left_1")] = 1e30
    traj = {"t": np.arange(n) * 0.1, "q": np.tile(robot.q_nominal, (n, 1)), "command": command,
            "pelvis_z": np.full(n, 1.0)}
    station = SimpleNamespace(handles=SimpleNamespace(robot=robot), layout=layout,
                              controller=SimpleNamespace(pelvis_z_nominal=1.0))
    rms = tracking_metrics(station, traj, None, settle_s=0.0)
    gap = layout.high[layout.index("left_1")] - layout.nominal[layout.index("left_1")]
    n_arm = sum(1 for ch in layout.spec.channels if ch.group == "manip" and ch.joint)
    assert rms["arms"] == pytest.approx(gap / np.sqrt(n_arm), rel=1e-6)
    head = layout.spec.group_slices()["head"]
    assert rms["head"] is None if head[0] == head[1] else rms["head"] == pytest.approx(0.0, abs=1e-9)
    assert rms["pelvis_height"] == pytest.approx(0.0)
