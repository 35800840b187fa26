"""Push-recovery study: the largest pelvis push survived, per direction, found by bisection."""

from __future__ import annotations

import numpy as np

from ..sim.closed_loop import run_scenario
from ..sim.scenario import Push, Scenario

DIRECTIONS = {"front": (1.0, 0.0), "back": (-1.0, 0.0), "left": (0.0, 1.0), "right": (0.0, -1.0)}
# "front" pushes the robot forward (force along +x, applied from behind).


def survives(robot: str, direction: str, force: float, duration: float, seed: int = 0) -> dict:
    ux, uy = DIRECTIONS[direction]
    scenario = Scenario(name=f"push_{direction}_{force:.0f}N", robot=robot, duration=4.0,
                        pushes=(Push(t=1.0, duration=duration, force=(ux * force, uy * force, 0.0)),))
    results, _ = run_scenario(scenario, seed=seed)
    return {"force_N": force, "fell": results.fell, "foot_slip_max_m": results.foot_slip_max_m,
            "qp_failures": results.qp["failures"]}


def largest_push(robot: str, direction: str, duration: float = 0.2, low: float = 0.0,
                 high: float = 800.0, resolution: float = 10.0, progress=None) -> dict:
    """Bisect the push magnitude between a survived `low` and a fallen `high`."""
    if direction not in DIRECTIONS:
        raise ValueError(f"unknown direction {direction!r}; valid: {', '.join(DIRECTIONS)}")
    trials = []
    top = survives(robot, direction, high, duration)
    trials.append(top)
    if not top["fell"]:
        return {"direction": direction, "duration_s": duration, "largest_survived_N": high,
                "first_fall_N": None, "trials": trials}
    while high - low > resolution:
        mid = 0.5 * (low + high)
        trial = survives(robot, direction, mid, duration)
        trials.append(trial)
        if trial["fell"]:
            high = mid
        else:
            low = mid
        if progress:
            progress(direction, low, high)
    return {"direction": direction, "duration_s": duration, "largest_survived_N": float(np.round(low, 1)),
            "first_fall_N": float(np.round(high, 1)), "trials": trials}
