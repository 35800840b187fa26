"""Gymnasium interface: one scored task episode as a `gymnasium.Env`, registered as ``HafDrake-v0``.

The agent is the 20 Hz command source: each step holds its whole-body command (or each of a
chunk of them) for one 50 ms command period of the same station as `run_task_episode`
(robot, task scene, whole-body controller, head camera), then observes the head image and
proprioception (and, with ``privileged=True``, the oracle state). The reward is the milestone
progress, the increase of the normalized score / 100, so an episode's return is its final
score / 100. It terminates on a fall (the rollouts' fall test) or on success (score 100) and is
truncated at the task's duration. ``reset(seed=s)`` starts task instance s.

`pydrake.gym.DrakeGymEnv` is not used: it observes a single output port (this observation is a
dictionary, the oracle part is no port at all), and in Drake 1.51.1 it ignores `info_handler`
and calls `reset_handler` with three arguments.

    import gymnasium as gym
    import haf_drake.gym_env  # registers HafDrake-v0
    env = gym.make("HafDrake-v0", task="toy_storage")
"""

from __future__ import annotations

from dataclasses import replace

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from controllers.command import CommandLayout

from ..sim.camera import rgb_array
from ..sim.plant import PlantConfig
from ..sim.robots import controller_config, controller_model, load_robot_spec
from ..sim.sources import COMMAND_PERIOD
from ..sim.station import StationConfig, initial_state, make_station
from .observation import proprio_names, proprioception
from .oracle import ORACLE_NAMES, oracle_state
from .rollout import SceneReader, TaskMonitor, place_robot
from .specs import Scorer, load_task, sample_instance

ENV_ID = "HafDrake-v0"


class HafDrakeEnv(gym.Env):
    """A task episode driven by whole-body commands.

    Args:
        task: task name (`haf_drake.tasks.task_names()`); an unknown one lists the valid ones.
        robot: robot spec name.
        chunk: commands per step; the action is (D,) for 1, else (chunk, D), executed in order.
        privileged: add the oracle state (target grasp point and goal in the heading frame).
        ood: draw the task's out-of-distribution instances.
        duration: simulated seconds before truncation (default: the task's duration).
        qp_solver: the whole-body QP's solver.
        render_mode: None or "rgb_array" (the head camera image).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": round(1.0 / COMMAND_PERIOD)}

    def __init__(self, task: str, *, robot: str = "talos", chunk: int = 1, privileged: bool = False,
                 ood: bool = False, duration: float | None = None, qp_solver: str = "osqp",
                 render_mode: str | None = None):
        self.task = load_task(task)
        if int(chunk) != chunk or chunk < 1:
            raise ValueError(f"chunk must be an integer >= 1, got {chunk!r}")
        if duration is not None and not (np.isfinite(duration) and duration > 0):
            raise ValueError(f"duration must be a positive number of seconds, got {duration!r}")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.robot, self.chunk, self.privileged, self.ood = robot, int(chunk), privileged, ood
        self.duration = float(duration if duration is not None else self.task.duration)
        self.qp_solver, self.render_mode = qp_solver, render_mode
        spec = load_robot_spec(robot)
        model = controller_model(spec)
        self.layout = CommandLayout.for_robot(model)
        shape = (self.layout.dim,) if self.chunk == 1 else (self.chunk, self.layout.dim)
        low, high = _float32_inside(self.layout.low, self.layout.high)
        self.action_space = spaces.Box(np.broadcast_to(low, shape), np.broadcast_to(high, shape), dtype=np.float32)
        cam = spec.camera
        observed = {"image": spaces.Box(0, 255, (cam.height, cam.width, 3), np.uint8),
                    "state": spaces.Box(-np.inf, np.inf, (len(proprio_names(model)),), np.float32)}
        if privileged:
            observed["oracle"] = spaces.Box(-np.inf, np.inf, (len(ORACLE_NAMES),), np.float32)
        self.observation_space = spaces.Dict(observed)
        self.simulator: Simulator | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Build the diagram for task instance `seed` (drawn from the env's generator if None)."""
        super().reset(seed=seed)
        if seed is None:
            seed = int(self.np_random.integers(2**31))
        inst = sample_instance(self.task, seed, self.ood)
        controller = replace(controller_config(self.robot), qp_solver=self.qp_solver)
        station = make_station(StationConfig(robot=self.robot, plant=PlantConfig(), controller=controller,
                                             objects=inst.scene_objects(), camera=True))
        builder = DiagramBuilder()
        builder.AddSystem(station.diagram)
        self.source = builder.AddSystem(ConstantVectorSource(station.layout.nominal))   # the agent's command, held
        builder.Connect(self.source.get_output_port(), station.diagram.GetInputPort("command"))
        diagram = builder.Build()
        self.reader, self.scorer = SceneReader(station), Scorer(inst)
        self.fall_info: dict = {"fell": False}
        self.simulator = Simulator(diagram)
        context = self.simulator.get_mutable_context()
        station.set_initial_state(context, place_robot(initial_state(station.handles, seed), station, inst.robot_start))
        self.simulator.set_monitor(TaskMonitor(station, self.reader, self.scorer, self.fall_info))
        self.simulator.Initialize()
        self.station, self.inst, self.seed = station, inst, seed
        self.source_context = self.source.GetMyMutableContextFromRoot(context)
        self.ticks, self.score = 0, 0.0
        return self._observe(), self._info()

    def step(self, action):
        """Hold each command of `action` for one command period; stop early once the episode ends."""
        if self.simulator is None:
            raise RuntimeError("call reset() before step()")
        commands = np.asarray(action, dtype=float)
        if commands.shape != self.action_space.shape:
            raise ValueError(f"action has shape {commands.shape}, expected {self.action_space.shape}")
        terminated = truncated = False
        for command in commands.reshape(self.chunk, -1):
            # Fetched anew for each command: getting the mutable value is what tells its readers.
            # NaN channels are held, out-of-range ones clamped by the controller's sanitizer.
            self.source.get_mutable_source_value(self.source_context).SetFromVector(command)
            self.ticks += 1
            self.simulator.AdvanceTo(min(self.ticks * COMMAND_PERIOD, self.duration))
            terminated = bool(self.fall_info["fell"] or self.scorer.done)
            truncated = not terminated and self._time() >= self.duration - 1e-9
            if terminated or truncated:
                break
        reward = (self.scorer.score - self.score) / 100.0
        self.score = self.scorer.score
        return self._observe(), reward, terminated, truncated, self._info()

    def render(self):
        return self._image() if self.render_mode == "rgb_array" else None

    def close(self):
        self.simulator = None

    def _time(self) -> float:
        return self.simulator.get_context().get_time()

    def _image(self) -> np.ndarray:
        return rgb_array(self.station.camera, self.simulator.get_context())

    def _observe(self) -> dict:
        plant = self.station.handles.plant
        x = plant.GetPositionsAndVelocities(plant.GetMyContextFromRoot(self.simulator.get_context()))
        scene, q, v = self.reader.read(x, self._time())
        obs = {"image": self._image(), "state": proprioception(q, v)}
        if self.privileged:
            obs["oracle"] = oracle_state(self.inst, scene)
        return obs

    def _info(self) -> dict:
        sanitize = self.station.controller.sanitize
        return {"score": self.scorer.score, "milestones": list(self.scorer.achieved),
                "fell": bool(self.fall_info["fell"]), "t": self._time(), "seed": self.seed,
                "instruction": self.inst.instruction,
                "command_events": {"nonfinite": sanitize.nonfinite_events, "clamped": sanitize.clamp_events}}


def _float32_inside(low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The float32 bounds nearest (low, high) within them: no action in the box is ever clamped."""
    lo, hi = low.astype(np.float32), high.astype(np.float32)
    lo = np.where(lo < low, np.nextafter(lo, np.float32(np.inf)), lo)
    hi = np.where(hi > high, np.nextafter(hi, np.float32(-np.inf)), hi)
    return lo, hi


if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point=f"{__name__}:HafDrakeEnv")
