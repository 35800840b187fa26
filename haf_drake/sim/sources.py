"""Small source systems for scripted studies: a 20 Hz command stream and pushes on a body."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce
from pydrake.systems.framework import LeafSystem

from controllers.robot_spec import SpecError


@dataclass(frozen=True)
class Push:
    """A constant world-frame force (N) on a body (default: the robot's base) from `t` for `duration` s."""

    t: float
    duration: float
    force: tuple[float, float, float]
    body: str | None = None  # default: the robot's base body

    def __post_init__(self):
        if self.t < 0:
            raise SpecError(f"t: {self.t:g} is before the start (needs t >= 0)")
        if not self.duration > 0:
            raise SpecError(f"duration: {self.duration:g} s needs to be > 0")


COMMAND_PERIOD = 0.05       # s: the whole-body command stream runs at 20 Hz (the one home of that fact)


class ScriptedCommandSource(LeafSystem):
    """Samples `script(t)` at the command rate and holds it (the 20 Hz command stream).

    Args:
        script: time -> whole-body command vector.
        dim: command dimension.
        period: command period in seconds (default `COMMAND_PERIOD`).

    Ports:
        output `command`: the held command vector.
    """

    def __init__(self, script: Callable[[float], np.ndarray], dim: int, period: float = COMMAND_PERIOD):
        super().__init__()
        self.script = script
        self._cmd = self.DeclareDiscreteState(np.asarray(script(0.0), dtype=float))
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclareStateOutputPort("command", self._cmd)

    def _update(self, context, discrete_state) -> None:
        discrete_state.set_value(self._cmd, np.asarray(self.script(context.get_time()), dtype=float))


class PushSource(LeafSystem):
    """Applies the scenario's pushes: constant world-frame forces on a body for a while.

    Ports:
        output `spatial_forces`: list of ExternallyAppliedSpatialForce for the plant.
    """

    def __init__(self, plant, pushes: tuple[Push, ...], default_body: str):
        super().__init__()
        self.items = []
        for push in pushes:
            body = plant.GetBodyByName(push.body or default_body)
            self.items.append((push, body.index()))
        self.DeclareAbstractOutputPort(
            "spatial_forces", lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]), self._calc)

    def _calc(self, context, output) -> None:
        t = context.get_time()
        forces = []
        for push, body_index in self.items:
            if push.t <= t < push.t + push.duration:
                f = ExternallyAppliedSpatialForce()
                f.body_index = body_index
                f.p_BoBq_B = np.zeros(3)
                f.F_Bq_W = SpatialForce(np.zeros(3), np.array(push.force))
                forces.append(f)
        output.set_value(forces)
