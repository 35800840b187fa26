"""Walking: footstep limits, the MPC's ZMP inside support, and walks in simulation."""

import logging

import numpy as np
import pytest

from controllers.footsteps import Footstep, FootstepPlanner
from controllers.lipm_mpc import LipmMpc, SupportSample
from controllers.support import hull_halfplanes, inside, rectangle_halfplanes
from haf_drake.sim.closed_loop import run_scenario
from haf_drake.sim.robots import ROBOTS
from haf_drake.sim.scenario import Scenario, Segment


def test_footsteps_respect_limits_and_never_cross():
    planner = FootstepPlanner()
    lim = planner.limits
    rng = np.random.default_rng(0)
    stance = Footstep("right", 0.0, -0.085, 0.0)
    heading = 0.0
    for _ in range(300):
        v = rng.uniform([-1.0, -0.5, -1.5], [1.0, 0.5, 1.5])          # far beyond what a step allows
        step, heading = planner.next_step(stance, v, heading)
        dx, dy, dyaw = stance.to_local(step)
        sign = 1.0 if step.side == "left" else -1.0
        assert step.side != stance.side
        assert -lim.max_backward - 1e-9 <= dx <= lim.max_forward + 1e-9
        assert lim.min_width - 1e-9 <= sign * dy <= lim.max_width + 1e-9     # on its own side: no crossing
        assert -lim.max_turn_in - 1e-9 <= sign * dyaw <= lim.max_turn_out + 1e-9
        stance = step
    assert planner.clamped_steps > 0


def test_stop_brings_the_feet_side_by_side_in_at_most_two_steps():
    planner = FootstepPlanner()
    stance = Footstep("left", 0.3, 0.1, 0.4)
    swing = Footstep("right", 0.1, -0.1, 0.1)
    heading = 0.5
    for n in range(1, 3):
        swing, stance = stance, planner.stop_step(stance, heading)
        if planner.side_by_side(swing, stance):
            break
    assert planner.side_by_side(swing, stance), f"not side by side after {n} stop steps"
    assert abs(stance.yaw - heading) < 0.02 and abs(swing.yaw - heading) < 0.02


def test_mpc_keeps_the_zmp_inside_support_while_stepping():
    left, right = Footstep("left", 0.0, 0.085, 0.0), Footstep("right", 0.0, -0.085, 0.0)
    half, margin = (0.10, 0.065), 0.02
    mpc = LipmMpc()
    x0 = np.zeros((3, 2))
    steps = [right, Footstep("left", 0.2, 0.085, 0.0), Footstep("right", 0.4, -0.085, 0.0)]

    def sample(t):
        # 0.5 s weight shift, then single support on each footstep for 0.6 s (0.15 s between).
        if t < 0.5:
            n, b = hull_halfplanes([left, right], half, margin)
            return SupportSample(n, b, (1 - t / 0.5) * np.zeros(2) + (t / 0.5) * right.xy)
        k = min(int((t - 0.5) // 0.75), len(steps) - 1)
        stance = steps[k]
        n, b = rectangle_halfplanes(stance, half, margin)
        return SupportSample(n, b, stance.xy)

    samples = [sample((k + 1) * 0.1) for k in range(16)]
    plan = mpc.solve(0.0, x0, samples, np.array([0.2, 0.0]), 0.88)
    assert plan.ok
    for s, z in zip(samples, plan.zmp):
        assert inside(s.normals, s.b, z, tol=1e-4)
    # The CoM heads along the footsteps.
    assert plan.com[-1, 0] > 0.1


def test_out_of_range_and_nan_move_commands_are_clamped_with_a_warning(caplog):
    from controllers.command import CommandLayout, CommandSanitizer
    from haf_drake.sim.robots import controller_model, load_robot_spec

    spec = load_robot_spec("talos")
    layout = CommandLayout.for_robot(controller_model(spec))
    sanitize = CommandSanitizer(layout)
    cmd = layout.nominal.copy()
    cmd[layout.index("vx")] = 3.0
    cmd[layout.index("yaw_rate")] = np.nan
    with caplog.at_level(logging.WARNING):
        clean = sanitize(cmd)
    assert clean[layout.index("vx")] == layout.high[layout.index("vx")]
    assert clean[layout.index("yaw_rate")] == 0.0
    assert "vx" in caplog.text and "yaw_rate" in caplog.text


def walk_then_stop(vx=0.25, vy=0.0, wz=0.0, walk_s=3.0, duration=7.5, robot="talos"):
    segs = [Segment("move.walk", "step", 0.5, 1.0), Segment("move.walk", "step", 0.5 + walk_s, 0.0)]
    for name, value in (("vx", vx), ("vy", vy), ("yaw_rate", wz)):
        if value:
            segs += [Segment(f"move.{name}", "step", 0.5, value), Segment(f"move.{name}", "step", 0.5 + walk_s, 0.0)]
    return Scenario(name="walk_then_stop", robot=robot, duration=duration, settle_s=1.0, segments=tuple(segs))


@pytest.mark.parametrize("robot", sorted(ROBOTS))
def test_a_short_walk_then_a_stop_and_standing_still(robot):
    """Every robot walks on its spec and the shared gait, stops with its feet side by side and
    stands still (G1 on Talos's gait: no per-robot controller tuning needed so far)."""
    results, run = run_scenario(walk_then_stop(robot=robot))
    assert not results.fell
    planner = run.station.controller.planner
    assert results.steps >= 4 and results.distance_m > 0.5
    assert planner.mode == "stand"                                   # stopped: back to double support
    left, right = planner.feet["left"], planner.feet["right"]
    assert planner.footsteps.side_by_side(left, right)              # feet side by side, parallel
    assert results.final_feet_moved_m < 1e-3                      # no shuffling once stopped
    assert results.final_stand_drift_m < 0.01
    assert results.qp["failures"] == 0 and results.mpc["failures"] == 0
    assert results.foot_slip_max_m < 5e-3


def test_walk_sideways_and_turn_briefly():
    results, _ = run_scenario(walk_then_stop(vx=0.0, vy=0.1, wz=0.2, walk_s=3.0, duration=6.5))
    assert not results.fell
    assert results.distance_m > 0.15
    assert results.final_yaw_deg > 20.0
