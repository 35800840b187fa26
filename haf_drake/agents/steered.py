"""The steered VLA policy (HAF-Steer, paper section 4): the receding-horizon VLA policy whose
every chunk starts from the noise a steering agent picks (features x -> actor z -> codec decode
(eq. 9) -> the VLA's stage-3 noise), and the loaders of a checkpoint and of a finished
steering run. Training the agent against the simulator is :mod:`haf_drake.experiments.steer_loop`.
"""

from __future__ import annotations

import time

import numpy as np

from .vla_policy import ChunkedVLAPolicy


class SteeredVLAPolicy(ChunkedVLAPolicy):
    """A ChunkedVLAPolicy whose every chunk is sampled from the agent's decoded noise
    (:class:`policies.steer.steering.SteeredPolicy`, the prefix encoded once per chunk); the
    decisions (features, latent) are kept for the replay buffer."""

    def __init__(self, run: str, agent, codec, *, deterministic: bool, seed: int = 0,
                 latency: str | float = "none", policy=None, kind: str | None = None):
        super().__init__(run, kind=kind, latency=latency, seed=seed, policy=policy)
        self.agent, self.codec, self.deterministic = agent, codec, deterministic
        self.steering = None

    def reset(self, inst, layout, robot) -> None:
        from policies.steer.steering import SteeredPolicy

        super().reset(inst, layout, robot)
        if self.steering is None:
            self.steering = SteeredPolicy(self.policy.model, self.agent, self.codec, num_steps=self.policy.num_steps)
            self.steering.generator = self.policy.generator     # the VLA's own sampling noise
        self.features: list[np.ndarray] = []
        self.latents: list[np.ndarray] = []

    def predict(self, obs) -> tuple[np.ndarray, float]:
        t0 = time.perf_counter()
        out = self.steering.act(self.policy.observation(obs.image, self.model_state(obs), obs.instruction),
                                self.deterministic)
        chunk = self.policy.to_robot_units(out["actions"])
        self.features.append(out["features"][0].numpy())
        self.latents.append(out["z"][0].numpy())
        return chunk, time.perf_counter() - t0


def load_vla(vla_run: str, robot: str, seed: int):
    """(LoadedPolicy, robot spec): the checkpoint, refused if made for another robot or layout."""
    from policies.checkpoint import read_meta
    from policies.layout import ActionLayout
    from policies.runtime import LoadedPolicy

    from ..sim.robots import controller_model, load_robot_spec
    from ..tasks.observation import proprio_names

    read_meta(vla_run)                     # a missing or corrupt checkpoint: refused before the robot model loads
    spec = load_robot_spec(robot)
    lp = LoadedPolicy(vla_run, expect_layout=ActionLayout(spec.group_slices()), expect_robot=spec.name,
                      expect_state_dim=len(proprio_names(controller_model(spec))), seed=seed)
    return lp, spec


def load_steered_policy(vla_run: str, steer_run: str, *, kind: str | None, seed: int,
                        latency: str | float = "none", robot: str = "talos") -> SteeredVLAPolicy:
    """The deterministic steered policy of a finished steering run, for evaluation."""
    from policies.steer.steering import load_steer_run

    lp, spec = load_vla(vla_run, robot, seed)
    agent, codec, _ = load_steer_run(steer_run, lp.model, robot=spec.name)
    return SteeredVLAPolicy(vla_run, agent, codec, deterministic=True, seed=seed, latency=latency, policy=lp,
                            kind=kind)
