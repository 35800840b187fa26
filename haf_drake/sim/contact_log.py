"""Logs the simulator's measured foot contact: per foot, total force and centre of pressure."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.plant import ContactResults
from pydrake.systems.framework import LeafSystem


class FootContactLogger(LeafSystem):
    """Samples the plant's contact results at `period`; arrays are read with `arrays()`.

    Ports:
        input `contact_results`: the plant's ContactResults.
    """

    def __init__(self, plant, instance, foot_bodies: dict[str, str], period: float = 1.0 / 128.0):
        super().__init__()
        self.sides = list(foot_bodies)
        self.body_side = {int(plant.GetBodyByName(name, instance).index()): k
                          for k, name in enumerate(foot_bodies.values())}
        self.port = self.DeclareAbstractInputPort("contact_results", AbstractValue.Make(ContactResults()))
        self.DeclarePeriodicPublishEvent(period, 0.0, self._log)
        self.t: list[float] = []
        self.force: list[np.ndarray] = []   # (sides, 3) world-frame force on each foot
        self.cop: list[np.ndarray] = []     # (sides, 3) world-frame centre of pressure (nan if unloaded)

    def _log(self, context) -> None:
        results = self.port.Eval(context)
        n = len(self.sides)
        force = np.zeros((n, 3))
        moment_xy = np.zeros((n, 2))
        body_side = self.body_side
        for i in range(results.num_point_pair_contacts()):
            info = results.point_pair_contact_info(i)
            kb, ka = body_side.get(int(info.bodyB_index())), body_side.get(int(info.bodyA_index()))
            if kb is None and ka is None:
                continue                                       # not a foot (fingers, objects)
            f_B = info.contact_force()                         # on body B, world frame
            p = info.contact_point()
            for k, sign in ((kb, 1.0), (ka, -1.0)):
                if k is not None:
                    force[k] += sign * f_B
                    moment_xy[k] += sign * f_B[2] * p[:2]
        cop = np.full((n, 3), np.nan)
        loaded = force[:, 2] > 1.0
        cop[loaded, :2] = moment_xy[loaded] / force[loaded, 2:3]
        cop[loaded, 2] = 0.0
        self.t.append(context.get_time())
        self.force.append(force)
        self.cop.append(cop)

    def arrays(self) -> dict:
        return {"t": np.array(self.t), "force": np.array(self.force), "cop": np.array(self.cop), "sides": self.sides}
