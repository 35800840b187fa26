"""Closed-loop simulation studies: build the diagram for a scenario, run it, score it."""

from __future__ import annotations

import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus
from pydrake.systems.primitives import VectorLogSink

from controllers.command import CommandLayout
from controllers.controller import ControllerConfig, WholeBodyController

from .bundle import SimBundle
from .contact_log import FootContactLogger
from .metrics import foot_slip, locomotion_metrics, logged_trajectories, qp_stats, tracking_metrics
from .plant import PlantConfig, RobotHandles, add_robot_plant, finalize_robot_plant
from .robots import load_robot_spec
from .scenario import CommandScript, Scenario, load_scenario
from .sources import PushSource, ScriptedCommandSource
from .viz import MeshcatSession
from .wbc_system import WholeBodyControllerSystem

LOG_PERIOD = 1.0 / 128.0
FALL_HEIGHT_DROP = 0.35      # m below the nominal pelvis height
FALL_TILT = 0.8              # rad of pelvis tilt


def build_closed_loop(spec_name: str, command_system, *, plant_config: PlantConfig | None = None,
                      pushes=(), meshcat: MeshcatSession | None = None, camera: bool = False,
                      controller_config: ControllerConfig | None = None, add_scene=None,
                      connect=None) -> SimBundle:
    """Robot + ground + whole-body controller fed by `command_system(layout)` (a LeafSystem factory).

    `add_scene(plant)` adds task objects before the plant is finalized (its return value is kept
    as `extras["scene"]`); `connect(builder, bundle_parts)` wires extra ports (e.g. the policy's
    view of the plant) once everything exists.
    """
    builder = DiagramBuilder()
    spec = load_robot_spec(spec_name)
    handles = add_robot_plant(builder, spec, plant_config, finalize=False)
    scene = add_scene(handles.plant) if add_scene is not None else None
    finalize_robot_plant(handles)
    layout = CommandLayout.for_robot(handles.robot)
    controller = WholeBodyController(handles.robot, layout, controller_config)
    wbc = builder.AddSystem(WholeBodyControllerSystem(controller, handles.state_map, controller.config.dt))
    plant = handles.plant
    builder.Connect(plant.get_state_output_port(handles.instance), wbc.state_port)
    builder.Connect(wbc.get_output_port(0), plant.get_actuation_input_port(handles.instance))
    builder.Connect(wbc.servo_port, plant.get_desired_state_input_port(handles.instance))
    source = builder.AddSystem(command_system(layout))
    builder.Connect(source.get_output_port(0), wbc.command_port)
    if pushes:
        push = builder.AddSystem(PushSource(plant, tuple(pushes), spec.base_body))
        builder.Connect(push.get_output_port(), plant.get_applied_spatial_force_input_port())
    state_log = builder.AddSystem(VectorLogSink(plant.get_state_output_port(handles.instance).size(), LOG_PERIOD))
    builder.Connect(plant.get_state_output_port(handles.instance), state_log.get_input_port())
    command_log = builder.AddSystem(VectorLogSink(layout.dim, LOG_PERIOD))
    builder.Connect(source.get_output_port(0), command_log.get_input_port())
    contact_log = builder.AddSystem(FootContactLogger(plant, handles.instance,
                                                      {s: f.body for s, f in spec.feet.items()}, LOG_PERIOD))
    builder.Connect(plant.get_contact_results_output_port(), contact_log.port)
    sensor = None
    if camera:
        from .camera import add_head_camera

        sensor = add_head_camera(builder, handles)
    if meshcat is not None:
        meshcat.add_to_builder(builder, handles.scene_graph)
    if connect is not None:
        connect(builder, handles, source, sensor)
    diagram = builder.Build()
    return SimBundle(diagram, handles, controller, wbc, layout, state_log, command_log, contact_log, meshcat, sensor,
                     extras={"scene": scene})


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


def fall_monitor(bundle: SimBundle, info: dict):
    handles = bundle.handles
    plant, smap = handles.plant, handles.state_map
    z_min = bundle.controller.pelvis_z_nominal - FALL_HEIGHT_DROP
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


def simulate(bundle: SimBundle, x0: np.ndarray, duration: float, *, realtime: bool = False,
             progress: bool = False, monitor=None, info: dict | None = None, setup=None) -> dict:
    """Run the diagram from x0; returns fell / timing info (logs stay in the bundle).

    `monitor` (default: the fall monitor) may end the run early; `setup(plant, plant_context)`
    sets the rest of the initial state (e.g. task objects).
    """
    simulator = Simulator(bundle.diagram)
    context = simulator.get_mutable_context()
    plant = bundle.handles.plant
    plant_context = plant.GetMyMutableContextFromRoot(context)
    plant.SetPositionsAndVelocities(plant_context, bundle.handles.instance, x0)
    if setup is not None:
        setup(plant, plant_context)
    info = {"fell": False} if info is None else info
    simulator.set_monitor(monitor or fall_monitor(bundle, info))
    if realtime:
        simulator.set_target_realtime_rate(1.0)
    simulator.Initialize()
    if bundle.meshcat is not None:
        bundle.meshcat.start(bundle.diagram, context)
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
    if bundle.meshcat is not None:
        bundle.meshcat.stop()
    info["sim_time_s"] = context.get_time()
    info["wall_time_s"] = wall
    info["rtf"] = context.get_time() / wall if wall > 0 else float("nan")
    info["context"] = context
    info["simulator"] = simulator
    return info


def build_scenario(scenario: Scenario, *, seed: int = 0, qp_solver: str | None = None,
                   meshcat: MeshcatSession | None = None) -> SimBundle:
    """The closed loop of a scenario: its plant and controller settings (`plant:`, `controller:`),
    its pushes and its command script (in `extras["script"]`); `qp_solver` overrides the scenario's."""
    scripts: dict = {}

    def make_source(layout):
        scripts["script"] = CommandScript(scenario, layout, seed)
        return ScriptedCommandSource(scripts["script"], layout.dim)

    controller_config = replace(scenario.controller, qp_solver=qp_solver or scenario.qp_solver)
    bundle = build_closed_loop(scenario.robot, make_source, plant_config=scenario.plant, pushes=scenario.pushes,
                               meshcat=meshcat, controller_config=controller_config)
    bundle.extras["script"] = scripts["script"]
    return bundle


def run_scenario(scenario: Scenario | str, *, robot: str | None = None, duration: float | None = None,
                 seed: int = 0, meshcat: bool = False, record: str | Path | None = None,
                 progress: bool = False, qp_solver: str | None = None) -> tuple[dict, SimBundle]:
    """Simulate a scripted scenario with the whole-body controller in the loop; returns (results, bundle).

    `qp_solver` (default: the scenario's, itself osqp by default) picks the whole-body QP's solver;
    `robot`, when given, must be the scenario's (its `robot:` field is never overridden)."""
    if isinstance(scenario, str):
        scenario = load_scenario(scenario)
    if robot is not None and robot != scenario.robot:
        raise ValueError(f"scenario {scenario.name!r} is written for robot {scenario.robot!r}, not {robot!r} "
                         "(its robot: field)")
    robot_name = scenario.robot
    duration = float(duration if duration is not None else scenario.duration)
    if not duration > 0:
        raise ValueError(f"duration {duration:g} s: needs to be > 0")
    session = MeshcatSession(live=meshcat, record=record) if (meshcat or record) else None
    bundle = build_scenario(scenario, seed=seed, qp_solver=qp_solver, meshcat=session)
    solver, script = bundle.controller.config.qp_solver, bundle.extras["script"]
    x0 = initial_state(bundle.handles, seed)
    info = simulate(bundle, x0, duration, realtime=meshcat, progress=progress)
    bundle.extras.update(context=info.pop("context"), simulator=info.pop("simulator"))
    traj = logged_trajectories(bundle)
    bundle.extras["trajectory"] = traj
    results = {
        "scenario": scenario.name, "robot": robot_name, "seed": seed, "duration_s": duration, "qp_solver": solver,
        "fell": bool(info["fell"]), "fall_time_s": info.get("fall_time_s"),
        "sim_time_s": info["sim_time_s"], "wall_time_s": info["wall_time_s"], "rtf": info["rtf"],
        "qp": qp_stats(bundle.wbc_system, bundle.controller),
        "tracking_rms": tracking_metrics(bundle, traj, script, scenario.settle_s),
        "foot_slip_max_m": foot_slip(traj),
        **locomotion_metrics(bundle, traj, script, scenario.settle_s),
        "command_events": {"nonfinite": bundle.controller.sanitize.nonfinite_events,
                           "clamped": bundle.controller.sanitize.clamp_events},
        "pushes": [{"t": p.t, "duration": p.duration, "force": list(p.force)} for p in scenario.pushes],
    }
    if session is not None and record:
        results["record"] = str(session.save(record))
    return results, bundle
