"""Task rollouts: the station with a task scene, driven by a policy emitting the 20 Hz command.

`run_task_episode` builds a station (`sim.station`) holding the task instance's objects, adds a
`PolicyCommandSystem` beside it in an outer diagram and connects them by port name: the
station's `full_state` and `head_image` into the policy system, its `command` back into the
station. The policy (scripted expert or VLA) runs in `PolicyCommandSystem`, a LeafSystem that
reads the full plant state through a `SceneReader`, builds an `Observation` (proprioception,
head camera on request, the instruction, and privileged object poses that only experts may
use), and holds the command it returns. A `TaskMonitor` scores the milestones at 10 Hz and ends
the episode when all three are reached (after a short settle) or when the robot falls.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, replace

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Diagram, DiagramBuilder, EventStatus, LeafSystem
from pydrake.systems.sensors import ImageRgba8U

from controllers.command import CommandLayout

from ..sim.plant import PlantConfig
from ..sim.robots import controller_config
from ..sim.sources import COMMAND_PERIOD
from ..sim.station import Station, StationConfig, fall_monitor, initial_state, make_station, simulate
from ..sim.viz import MeshcatSession
from .observation import proprioception
from .oracle import oracle_state
from .specs import SceneState, Scorer, TaskInstance, load_task, sample_instance

SCORE_PERIOD = 0.1
SETTLE_AFTER_DONE = 1.0     # s simulated after the last milestone


@dataclass
class Observation:
    t: float
    tick: int
    q: np.ndarray                    # Pinocchio free-flyer configuration (privileged: world pose)
    v: np.ndarray
    state: np.ndarray                # observation.state (proprioception)
    instruction: str
    scene: SceneState                # privileged: object poses, for experts and analysis only
    image: np.ndarray | None = None  # head camera RGB (H, W, 3) uint8, when the policy asked


class TaskPolicy:
    """What a policy implements to drive a task rollout: `reset`, `act` and, where it reads the
    head image, `wants_image`. The optional features are declared here with their defaults, so
    the rollout reads them by name:

    * `record_from`: simulated seconds from which a recorded rollout keeps its ticks.
    * `uses_camera`: the policy reads the head image (the station then renders it).
    * `last_label`: the command a dataset records for the last tick where it is not the one
      executed (DART: the clean command under the noisy one); None: the executed one.
    * `events`: the script's timeline, (t, what, details) tuples; None for a policy without one.
    * `episode_stats()`: per-episode figures added to the rollout's row.
    """

    record_from: float = 0.0
    uses_camera: bool = False
    last_label: np.ndarray | None = None
    events: list[tuple[float, str, dict]] | None = None

    def episode_stats(self) -> dict:
        return {}

    def reset(self, inst: TaskInstance, layout: CommandLayout, robot) -> None:
        raise NotImplementedError

    def wants_image(self, tick: int) -> bool:
        return False

    def act(self, obs: Observation) -> np.ndarray:
        raise NotImplementedError


class SceneReader:
    """Reads object poses, grasp points and the pelvis of a station from a full plant state
    vector (the station's `full_state`)."""

    def __init__(self, station: Station):
        self.plant = station.handles.plant
        self.context = self.plant.CreateDefaultContext()
        self.placed = {k: p for k, p in station.objects.items() if p.bodies}
        self.robot = station.handles.robot
        self.smap = station.handles.state_map
        self.instance = station.handles.instance
        spec = self.robot.spec
        self.grippers = {side: (self.plant.GetFrameByName(g.frame, self.instance), np.array(g.grasp_point))
                         for side, g in spec.grippers.items()}
        self.pelvis = self.plant.GetBodyByName(spec.base_body, self.instance)
        self.z_nominal = station.controller.pelvis_z_nominal

    def read(self, x_full: np.ndarray, t: float) -> tuple[SceneState, np.ndarray, np.ndarray]:
        plant, ctx = self.plant, self.context
        plant.SetPositionsAndVelocities(ctx, x_full)
        objects, speeds = {}, {}
        for name, p in self.placed.items():
            objects[name] = [plant.EvalBodyPoseInWorld(ctx, b) for b in p.bodies]
            speeds[name] = max(float(np.linalg.norm(plant.EvalBodySpatialVelocityInWorld(ctx, b).translational()))
                               for b in p.bodies)
        grasp = {side: f.CalcPoseInWorld(ctx) @ pt for side, (f, pt) in self.grippers.items()}
        X_WP = plant.EvalBodyPoseInWorld(ctx, self.pelvis)
        scene = SceneState(t, objects, speeds, grasp, X_WP, self.z_nominal - float(X_WP.translation()[2]))
        x_robot = plant.GetPositionsAndVelocities(ctx, self.instance)
        q, v = self.smap.drake_to_pin(x_robot)
        return scene, q, v


class PolicyCommandSystem(LeafSystem):
    """Calls the policy every 50 ms and holds its command; records the episode if asked.

    Args:
        policy: what decides the command (reset by the caller before the run).
        inst: the task instance (its instruction goes into every observation).
        layout: the command layout.
        reader: decodes the station's full plant state into the scene and the robot's (q, v).
        image_shape: (width, height) of the head camera's image.
        record: also keep frames and oracle states (states, actions and object poses are kept
            from `policy.record_from` on in any case).

    Ports:
        input  `full_state`: the station's `full_state` (robot and free objects).
        input  `head_image`: the station's `head_image` (left unconnected without a camera).
        output `command`: the held whole-body command, into the station's `command`.
    """

    def __init__(self, policy: TaskPolicy, inst: TaskInstance, layout: CommandLayout, reader: SceneReader,
                 image_shape: tuple[int, int], record: bool):
        super().__init__()
        self.policy, self.layout, self.record = policy, layout, record
        self.reader = reader
        self.inst, self.instruction = inst, inst.instruction
        self.state_port = self.DeclareVectorInputPort("full_state", reader.plant.num_multibody_states())
        self.image_port = self.DeclareAbstractInputPort("head_image", AbstractValue.Make(ImageRgba8U(*image_shape)))
        self._cmd = self.DeclareDiscreteState(layout.nominal.copy())
        self.DeclarePeriodicDiscreteUpdateEvent(COMMAND_PERIOD, 0.0, self._update)
        self.DeclareStateOutputPort("command", self._cmd)
        self.tick = 0
        self.frames: list[np.ndarray] = []
        self.states: list[np.ndarray] = []
        self.actions: list[np.ndarray] = []
        self.object_poses: list[np.ndarray] = []
        self.oracle: list[np.ndarray] = []
        self.policy_wall_s: list[float] = []
        self.last_scene: SceneState | None = None

    def _update(self, context, discrete_state) -> None:
        x, t = self.state_port.Eval(context), context.get_time()
        scene, q, v = self.reader.read(x, t)
        recording = self.record and t >= self.policy.record_from - 1e-9
        want = recording or self.policy.wants_image(self.tick)
        image = None
        if want and self.image_port.HasValue(context):
            image = np.array(self.image_port.Eval(context).data[:, :, :3], copy=True)
        obs = Observation(t, self.tick, q, v, proprioception(q, v), self.instruction, scene, image)
        t0 = time.perf_counter()
        cmd = np.asarray(self.policy.act(obs), dtype=float)
        self.policy_wall_s.append(time.perf_counter() - t0)
        discrete_state.set_value(self._cmd, cmd)
        self.last_scene = scene
        if t >= self.policy.record_from - 1e-9:
            # The trace (states, actions, poses: a few hundred kB an episode) is always kept, for
            # the episode's coordination metrics; frames and oracle states only when recording.
            self.states.append(obs.state)
            # DART: a noisy expert executes `cmd` but labels the step with its clean command.
            label = self.policy.last_label
            self.actions.append(np.asarray(cmd if label is None else label, np.float32))
            self.object_poses.append(_flat_poses(scene))
        if recording:
            self.frames.append(image)
            self.oracle.append(oracle_state(self.inst, scene))
        self.tick += 1


POSE_FIELDS = ("x", "y", "z", "qw", "qx", "qy", "qz")


def _flat_poses(scene: SceneState) -> np.ndarray:
    """The pelvis, then each free object's first body, as (x, y, z, qw, qx, qy, qz); objects in
    sorted name order."""
    out = []
    for X in [scene.pelvis] + [scene.objects[name][0] for name in sorted(scene.objects)]:
        out += list(X.translation()) + list(X.rotation().ToQuaternion().wxyz())
    return np.array(out, np.float32)


def object_pose_names(inst: TaskInstance) -> list[str]:
    free = sorted(n for n, m in inst.models.items() if not m.static)
    return [f"{n}.{c}" for n in ["pelvis"] + free for c in POSE_FIELDS]


class TaskMonitor:
    """Scores at 10 Hz inside the simulator monitor; stops on a fall or once all is done."""

    def __init__(self, station: Station, reader: SceneReader, scorer: Scorer, info: dict):
        self.fall = fall_monitor(station, info)
        self.plant = station.handles.plant
        self.reader, self.scorer, self.info = reader, scorer, info
        self.next_t = 0.0
        self.done_t: float | None = None

    def __call__(self, root_context):
        status = self.fall(root_context)
        if self.info.get("fell"):
            return status
        t = root_context.get_time()
        if t + 1e-9 >= self.next_t:
            self.next_t = t + SCORE_PERIOD
            x = self.plant.GetPositionsAndVelocities(self.plant.GetMyContextFromRoot(root_context))
            scene, _, _ = self.reader.read(x, t)
            self.scorer.update(scene)
            if self.scorer.done and self.done_t is None:
                self.done_t = t
        if self.done_t is not None and t >= self.done_t + SETTLE_AFTER_DONE:
            return EventStatus.ReachedTermination(self.plant, "all milestones reached")
        return EventStatus.Succeeded()


@dataclass
class EpisodeSummary:
    """What one rollout scored and cost: the record of an episode (`to_json`: its result row)."""

    task: str
    seed: int
    ood: bool
    instruction: str
    score: float
    milestones: list[bool]
    milestone_times_s: list[float | None]
    closest_grasp_m: float | None       # nearest a hand's grasp point came to the item's
    fell: bool
    fall_time_s: float | None
    duration_s: float                   # simulated
    wall_time_s: float
    rtf: float
    qp_failures: int
    policy_ms_mean: float | None
    record: str | None = None           # the Meshcat recording written, if one was asked for

    @property
    def success(self) -> bool:
        return success(self.to_json())

    def to_json(self) -> dict:
        row = asdict(self)
        if row["record"] is None:
            del row["record"]
        return row


@dataclass
class EpisodeResult:
    """One rollout: its summary, the root diagram (the station and the policy system) it ran in,
    the station, the task instance, the policy system (its per-tick records) and the recording."""

    summary: EpisodeSummary
    diagram: Diagram
    station: Station
    instance: TaskInstance
    policy_system: PolicyCommandSystem
    recording: dict = field(default_factory=dict)


def success(summary: dict) -> bool:
    """An episode's success (of its result row): every milestone reached (score 100), no fall."""
    return summary.get("score", 0.0) >= 100.0 - 1e-6 and not summary.get("fell", False)

def place_robot(x0: np.ndarray, station: Station, start: tuple[float, float, float]) -> np.ndarray:
    """Move the standing robot's floating base to (x, y, yaw) on the floor, keeping it at rest."""
    import pinocchio as pin

    smap = station.handles.state_map
    q, v = smap.drake_to_pin(x0)
    x, y, yaw = start
    X_new = pin.SE3(pin.rpy.rpyToMatrix(0.0, 0.0, yaw), np.array([x, y, 0.0])) * pin.XYZQUATToSE3(q[:7])
    q[:7] = pin.SE3ToXYZQUAT(X_new)
    return smap.pin_to_drake(q, np.zeros_like(v))


def run_task_episode(task: str, seed: int, policy: TaskPolicy, *, ood: bool = False, robot: str = "talos",
                     record: bool = False, duration: float | None = None, meshcat: bool = False,
                     record_html: str | None = None, progress: bool = False,
                     qp_solver: str = "osqp") -> EpisodeResult:
    """One scored rollout of `task` (seeded scene and instruction) driven by `policy`; `qp_solver`
    names the solver of the whole-body QP."""
    spec = load_task(task)
    inst = sample_instance(spec, seed, ood)
    session = MeshcatSession(live=meshcat, record=record_html) if (meshcat or record_html) else None
    controller = replace(controller_config(robot), qp_solver=qp_solver)
    config = StationConfig(robot=robot, plant=PlantConfig(), controller=controller,
                           objects=inst.scene_objects(), camera=record or policy.uses_camera)
    station = make_station(config, meshcat=session)
    reader = SceneReader(station)
    camera = station.handles.robot.spec.camera
    builder = DiagramBuilder()
    builder.AddSystem(station.diagram)
    system = builder.AddSystem(PolicyCommandSystem(policy, inst, station.layout, reader,
                                                   (camera.width, camera.height), record))
    builder.Connect(station.diagram.GetOutputPort("full_state"), system.state_port)
    if station.camera is not None:
        builder.Connect(station.diagram.GetOutputPort("head_image"), system.image_port)
    builder.Connect(system.get_output_port(), station.diagram.GetInputPort("command"))
    diagram = builder.Build()
    policy.reset(inst, station.layout, station.handles.robot)
    x0 = place_robot(initial_state(station.handles, seed), station, inst.robot_start)
    scorer = Scorer(inst)
    info: dict = {"fell": False}
    monitor = TaskMonitor(station, reader, scorer, info)
    duration = float(duration if duration is not None else spec.duration)
    sim = simulate(diagram, station, x0, duration, realtime=meshcat, progress=progress, monitor=monitor, info=info)
    summary = EpisodeSummary(
        task=task, seed=seed, ood=ood, instruction=inst.instruction,
        **scorer.summary(), fell=bool(info.get("fell")), fall_time_s=info.get("fall_time_s"),
        duration_s=sim["sim_time_s"], wall_time_s=sim["wall_time_s"], rtf=sim["rtf"],
        qp_failures=station.controller.qp.failures,
        policy_ms_mean=1e3 * float(np.mean(system.policy_wall_s)) if system.policy_wall_s else None,
        record=str(session.save(record_html)) if session is not None and record_html else None)
    result = EpisodeResult(summary, diagram, station, inst, system)
    if record:
        def stacked(rows: list, dtype=np.float32) -> np.ndarray:   # nothing recorded: zero rows
            return np.stack(rows).astype(dtype) if rows else np.zeros((0,), dtype)

        result.recording = {
            "frames": stacked(system.frames, np.uint8),
            "state": stacked(system.states), "action": stacked(system.actions),
            "object_poses": stacked(system.object_poses), "object_pose_names": object_pose_names(inst),
            "oracle": stacked(system.oracle),
        }
    return result
