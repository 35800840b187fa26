"""The station: robot, scene, whole-body controller, loggers and head camera in one Diagram.

`make_station(config)` builds everything the closed loop needs below the 20 Hz command from a
typed `StationConfig` and returns a `Station`: the Diagram, with named exported ports, and typed
handles of what is inside it. Callers (scripted scenarios, task rollouts, the gymnasium env,
benchmarks) add the station and their own command source to an outer `DiagramBuilder` and
connect by port name, as Drake's manipulation station does:

    station = make_station(StationConfig(robot="talos"))
    builder = DiagramBuilder()
    builder.AddSystem(station.diagram)
    source = builder.AddSystem(ScriptedCommandSource(script, station.layout.dim))
    builder.Connect(source.get_output_port(), station.diagram.GetInputPort("command"))
    diagram = builder.Build()

Ports of `Station.diagram`:
    input  `command`: the whole-body command vector (robot spec layout), held at 20 Hz by the
        caller's source; the controller sanitizes it (clamps, holds non-finite channels).
    output `plant_state`: the robot instance's Drake state [q; v].
    output `full_state`: the whole plant's state (robot and free scene objects), for readers of
        the scene.
    output `contact_results`: the plant's ContactResults.
    output `actuation`: the controller's joint torques (instance actuator order).
    output `head_image`: the head camera's RGBA image; only when `config.camera` is on.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder, EventStatus, LeafSystem
from pydrake.systems.primitives import VectorLogSink
from pydrake.systems.sensors import RgbdSensor

from controllers.command import CommandLayout
from controllers.controller import ControllerConfig, WholeBodyController

from .contact_log import FootContactLogger
from .objects import PlacedObject, SceneObject, add_object, set_start_pose
from .plant import PlantConfig, RobotHandles, add_robot_plant, finalize_robot_plant
from .robots import controller_config, load_robot_spec
from .sources import Push, PushSource
from .viz import MeshcatSession
from .wbc_system import WholeBodyControllerSystem

LOG_PERIOD = 1.0 / 128.0        # s: state, command and foot contact logs
FALL_HEIGHT_DROP = 0.35         # m below the nominal pelvis height
FALL_TILT = 0.8                 # rad of pelvis tilt


@dataclass(frozen=True)
class StationConfig:
    """What a station is built from.

    Args:
        robot: robot spec name (`models/<robot>.yaml`).
        plant: simulation settings of the plant (time step, contact, ground, gripper servos).
        controller: the whole-body controller's settings (QP solver, weights, rates); None: the
            robot's (`robots.controller_config`).
        objects: the scene: objects added to the plant in this order (none: the bare ground).
        camera: add the head camera (and the `head_image` output).
        pushes: constant world-frame forces on bodies for a while (scripted disturbances).
    """

    robot: str = "talos"
    plant: PlantConfig = field(default_factory=PlantConfig)
    controller: ControllerConfig | None = None
    objects: tuple[SceneObject, ...] = ()
    camera: bool = False
    pushes: tuple[Push, ...] = ()


@dataclass
class Station:
    """A built station: its Diagram (ports in the module docstring) and what is inside it.

    Attributes:
        config: what it was built from.
        diagram: the Diagram to add to an outer builder.
        handles: the plant, scene graph, robot instance, controller model and state map.
        layout: the command layout of the robot.
        controller: the pydrake-free whole-body controller.
        wbc_system: the controller's LeafSystem (its tick log).
        state_log, command_log: robot state and received command, every `LOG_PERIOD`.
        contact_log: measured foot contact, every `LOG_PERIOD`.
        objects: the scene's objects as placed in the plant (bodies, start poses), by name.
        camera: the head RgbdSensor, or None.
        meshcat: the Meshcat session drawing the scene graph, or None.

    Once `diagram` is inside an outer diagram, contexts of its systems come from the outer root
    context (`handles.plant.GetMyContextFromRoot(root_context)`), as `simulate` does.
    """

    config: StationConfig
    diagram: Diagram
    handles: RobotHandles
    layout: CommandLayout
    controller: WholeBodyController
    wbc_system: WholeBodyControllerSystem
    state_log: VectorLogSink
    command_log: VectorLogSink
    contact_log: FootContactLogger
    objects: dict[str, PlacedObject]
    camera: RgbdSensor | None = None
    meshcat: MeshcatSession | None = None

    def set_initial_state(self, root_context, x0: np.ndarray) -> None:
        """Put the robot at x0 (its Drake state [q; v]) and the scene's free objects at their start
        poses, at rest, in the plant's context inside `root_context`."""
        plant = self.handles.plant
        plant_context = plant.GetMyMutableContextFromRoot(root_context)
        plant.SetPositionsAndVelocities(plant_context, self.handles.instance, x0)
        for placed in self.objects.values():
            set_start_pose(plant, plant_context, placed)


def make_station(config: StationConfig, *, meshcat: MeshcatSession | None = None) -> Station:
    """Build the station of `config`: the free-floating robot on the ground with the scene's
    objects, the whole-body controller fed by the `command` input, pushes, loggers, the head
    camera if asked and `meshcat`'s visualizer if given."""
    builder = DiagramBuilder()
    spec = load_robot_spec(config.robot)
    handles = add_robot_plant(builder, spec, config.plant, finalize=False)
    plant = handles.plant
    objects = {o.name: add_object(plant, o.name, o.model, o.X_WO) for o in config.objects}
    finalize_robot_plant(handles)
    layout = CommandLayout.for_robot(handles.robot)
    controller = WholeBodyController(handles.robot, layout, config.controller or controller_config(config.robot))
    wbc = builder.AddSystem(WholeBodyControllerSystem(controller, handles.state_map, controller.config.dt))
    wbc.set_name("whole_body_controller")
    robot_state = plant.get_state_output_port(handles.instance)
    builder.Connect(robot_state, wbc.state_port)
    builder.Connect(wbc.get_output_port(0), plant.get_actuation_input_port(handles.instance))
    builder.Connect(wbc.servo_port, plant.get_desired_state_input_port(handles.instance))
    builder.ExportInput(wbc.command_port, "command")
    if config.pushes:
        push = builder.AddSystem(PushSource(plant, tuple(config.pushes), spec.base_body))
        builder.Connect(push.get_output_port(), plant.get_applied_spatial_force_input_port())
    state_log = builder.AddSystem(VectorLogSink(robot_state.size(), LOG_PERIOD))
    state_log.set_name("state_log")
    builder.Connect(robot_state, state_log.get_input_port())
    command_log = builder.AddSystem(VectorLogSink(layout.dim, LOG_PERIOD))
    command_log.set_name("command_log")
    builder.ConnectInput("command", command_log.get_input_port())
    contact_log = builder.AddSystem(FootContactLogger(plant, handles.instance,
                                                      {s: f.body for s, f in spec.feet.items()}, LOG_PERIOD))
    contact_log.set_name("contact_log")
    builder.Connect(plant.get_contact_results_output_port(), contact_log.port)
    builder.ExportOutput(robot_state, "plant_state")
    builder.ExportOutput(plant.get_state_output_port(), "full_state")
    builder.ExportOutput(plant.get_contact_results_output_port(), "contact_results")
    builder.ExportOutput(wbc.get_output_port(0), "actuation")
    sensor = None
    if config.camera:
        from .camera import add_head_camera

        sensor = add_head_camera(builder, handles)
        builder.ExportOutput(sensor.color_image_output_port(), "head_image")
    if meshcat is not None:
        meshcat.add_to_builder(builder, handles.scene_graph)
    diagram = builder.Build()
    diagram.set_name("station")
    return Station(config, diagram, handles, layout, controller, wbc, state_log, command_log, contact_log,
                   objects, sensor, meshcat)


def with_command_source(station: Station, source: LeafSystem) -> Diagram:
    """The root diagram of the simplest closed loop: `station` driven by `source`'s output port 0
    (a scripted source, a held command)."""
    builder = DiagramBuilder()
    builder.AddSystem(station.diagram)
    builder.AddSystem(source)
    builder.Connect(source.get_output_port(0), station.diagram.GetInputPort("command"))
    return builder.Build()


# ---------------------------------------------------------------- running a diagram holding a station

def initial_state(handles: RobotHandles, seed: int, jitter: float = 0.02) -> np.ndarray:
    """Nominal standing state; `seed` jitters the upper-body joints by up to `jitter` rad."""
    robot = handles.robot
    q = robot.q_nominal.copy()
    rng = np.random.default_rng(seed)
    upper = [k for k, j in enumerate(robot.joints) if not j.name.startswith("leg_")]
    for k in upper:
        q[robot.joints[k].idx_q] += rng.uniform(-jitter, jitter)
    q[7:] = np.clip(q[7:], robot.q_min, robot.q_max)
    return handles.state_map.pin_to_drake(q, np.zeros(robot.nv))


def fall_monitor(station: Station, info: dict):
    """A simulator monitor (of the root context) ending the run when the robot falls: the pelvis
    `FALL_HEIGHT_DROP` below nominal, tilted beyond `FALL_TILT`, or a non-finite state."""
    handles = station.handles
    plant, smap = handles.plant, handles.state_map
    z_min = station.controller.pelvis_z_nominal - FALL_HEIGHT_DROP
    b, cos_tilt = smap.base_q0, math.cos(FALL_TILT)

    def monitor(root_context):
        x = plant.GetPositions(plant.GetMyContextFromRoot(root_context), handles.instance)
        qw, qx, qy, qz, _, _, z = x[b:b + 7].tolist()
        up_z = 1.0 - 2.0 * (qx * qx + qy * qy)          # z component of the pelvis z axis
        # Tilt beyond FALL_TILT <=> up_z below its cosine; a non-finite state sums to nan or inf
        # (positions only: a non-finite velocity makes the positions non-finite one step later).
        if z < z_min or up_z < cos_tilt or not math.isfinite(x.sum()):
            info["fell"] = True
            info["fall_time_s"] = root_context.get_time()
            return EventStatus.ReachedTermination(plant, "the robot fell")
        return EventStatus.Succeeded()

    return monitor


def simulate(diagram: Diagram, station: Station, x0: np.ndarray, duration: float, *, realtime: bool = False,
             progress: bool = False, monitor=None, info: dict | None = None) -> dict:
    """Run `diagram` (a root diagram holding `station`) from the robot state x0; returns fell /
    timing info, the simulator and its context (the logs stay in the station's loggers).

    The scene's free objects start at their start poses; `monitor` (default: the fall monitor)
    may end the run early.
    """
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    station.set_initial_state(context, x0)
    info = {"fell": False} if info is None else info
    simulator.set_monitor(monitor or fall_monitor(station, info))
    if realtime:
        simulator.set_target_realtime_rate(1.0)
    simulator.Initialize()
    if station.meshcat is not None:
        station.meshcat.start(diagram, context)
    wall0 = time.perf_counter()
    chunk = 0.25
    steps = max(1, int(np.ceil(duration / chunk)))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=duration, desc="sim", unit="sim s", leave=False,
                   bar_format="{l_bar}{bar}| {n:.2f}/{total:.2f} s [{elapsed}<{remaining}]")
    for k in range(steps):
        status = simulator.AdvanceTo(min(duration, (k + 1) * chunk))
        if bar:
            bar.update(min(duration, (k + 1) * chunk) - bar.n)
        if status.reason() == status.ReturnReason.kReachedTerminationCondition:
            break
    if bar:
        bar.close()
    wall = time.perf_counter() - wall0
    if station.meshcat is not None:
        station.meshcat.stop()
    info["sim_time_s"] = context.get_time()
    info["wall_time_s"] = wall
    info["rtf"] = context.get_time() / wall if wall > 0 else float("nan")
    info["context"] = context
    info["simulator"] = simulator
    return info
