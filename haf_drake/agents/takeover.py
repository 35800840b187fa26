"""Expert takeover (DAgger-style data): a learned policy drives until a switch time, then the
scripted expert takes the task over from the state the learner left, from the milestones
already reached, and finishes it. Only the expert's segment is recorded.

The switch time of each seed is drawn in a window where the learner's failures happen (its
approach, stop and reach), so the recorded segments show how to recover from the states the
learner itself reaches.
"""

from __future__ import annotations

import numpy as np

from ..tasks.rollout import Observation, TaskPolicy
from ..tasks.specs import Scorer
from .experts import ScriptedExpert, holding_sides, resume_point

DEFAULT_WINDOW = (4.0, 16.0)      # s: the approach, stop and reach of Basket Transfer and Toy Storage
EXPERT_TIME = 50.0                # s an expert is given after the switch (its whole script: 35-45 s)


def switch_time(seed: int, window: tuple[float, float] = DEFAULT_WINDOW) -> float:
    """The seed's switch time, uniform in `window` (the same for every rerun of the seed)."""
    lo, hi = window
    if not 0.0 <= lo <= hi:
        raise ValueError(f"switch window {lo}-{hi}: needs 0 <= start <= end (seconds)")
    return round(float(np.random.default_rng([seed, 7727]).uniform(lo, hi)), 2)


def takeover_duration(task_duration: float, switch_t: float) -> float:
    """Simulated seconds of a takeover episode: the task's, or long enough that an expert taken
    over late (back to the start of its script, the learner having dropped the item) can finish."""
    return max(float(task_duration), float(switch_t) + EXPERT_TIME)


class TakeoverPolicy(TaskPolicy):
    """`learner` until `switch_t` (simulated seconds), then a :class:`ScriptedExpert` (with
    DART `noise` if asked) resumed from the milestones reached; records from `switch_t` on."""

    uses_camera = True

    def __init__(self, learner: TaskPolicy, switch_t: float, *, noise: float = 0.0, seed: int = 0):
        self.learner, self.switch_t = learner, float(switch_t)
        self.record_from = self.switch_t
        self.noise, self.seed = noise, seed
        self.expert: ScriptedExpert | None = None
        self.refused: str | None = None            # why the expert could not take over, if so
        self.reached_at_switch: int | None = None  # milestones latched at the switch

    def reset(self, inst, layout, robot) -> None:
        self.inst, self.layout, self.robot = inst, layout, robot
        self.learner.reset(inst, layout, robot)
        self.scorer = Scorer(inst)
        self.expert, self.refused, self.reached_at_switch, self.last = None, None, None, layout.nominal.copy()
        self.last_label = self.last.copy()

    def wants_image(self, tick: int) -> bool:
        return self.learner.wants_image(tick)

    def act(self, obs: Observation) -> np.ndarray:
        self.scorer.update(obs.scene)
        if self.expert is None and obs.t >= self.switch_t - 1e-9 and self.refused is None:
            done = self.reached_at_switch = sum(self.scorer.achieved)
            task = self.inst.spec.name
            holding = self.scorer.holds_now(0, obs.scene) or (
                done >= 1 and self.scorer.in_hand(obs.scene, holding_sides(task)))
            start = resume_point(task, done, holding)
            if start is not None and done < 3:
                self.expert = ScriptedExpert(noise=self.noise, seed=self.seed, resume=start)
                self.expert.reset(self.inst, self.layout, self.robot)
                self.expert.take_over(self.last)
            else:
                self.refused = f"{done} milestones reached by {self.switch_t} s"
        if self.expert is None:
            self.last = np.asarray(self.learner.act(obs), float)
            self.last_label = self.last.copy()
            return self.last.copy()
        cmd = self.expert.act(obs)
        self.last_label = self.expert.last_label
        return cmd

    @property
    def milestones_at_switch(self) -> int | None:
        """Milestones reached (latched) when the expert took over; None if it did not."""
        return None if self.expert is None else self.reached_at_switch

    @property
    def resumed_from(self) -> int | None:
        """The milestones the expert's script resumed after (0 where the learner dropped the item)."""
        return None if self.expert is None else self.expert.resume

    @property
    def events(self) -> list:
        return [] if self.expert is None else self.expert.events

    def episode_stats(self) -> dict:
        return {**self.learner.episode_stats(), "switch_t": self.switch_t, "taken_over": self.expert is not None,
                "milestones_at_switch": self.milestones_at_switch, "resumed_from": self.resumed_from,
                "takeover_refused": self.refused}
