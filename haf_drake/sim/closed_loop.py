"""Scripted scenarios on the station: build the closed loop of a scenario, run it, score it."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Context, Diagram

from .metrics import foot_slip, locomotion_metrics, logged_trajectories, qp_stats, tracking_metrics
from .scenario import CommandScript, Scenario, load_scenario
from .sources import ScriptedCommandSource
from .station import Station, StationConfig, initial_state, make_station, simulate, with_command_source
from .viz import MeshcatSession


@dataclass
class ScenarioRun:
    """A scenario's closed loop: the root diagram (the station driven by the scenario's command
    script) and, once run (`run_scenario`), its simulator, final context and logged trajectory."""

    scenario: Scenario
    diagram: Diagram
    station: Station
    script: CommandScript
    simulator: Simulator | None = None
    context: Context | None = None
    trajectory: dict | None = None


def build_scenario(scenario: Scenario, *, seed: int = 0, qp_solver: str | None = None,
                   meshcat: MeshcatSession | None = None) -> ScenarioRun:
    """The closed loop of a scenario: a station with its plant and controller settings (`plant:`,
    `controller:`) and its pushes, driven by its command script; `qp_solver` overrides the
    scenario's."""
    controller = replace(scenario.controller, qp_solver=qp_solver or scenario.qp_solver)
    station = make_station(StationConfig(robot=scenario.robot, plant=scenario.plant, controller=controller,
                                         pushes=tuple(scenario.pushes)), meshcat=meshcat)
    script = CommandScript(scenario, station.layout, seed)
    diagram = with_command_source(station, ScriptedCommandSource(script, station.layout.dim))
    return ScenarioRun(scenario, diagram, station, script)


def run_scenario(scenario: Scenario | str, *, robot: str | None = None, duration: float | None = None,
                 seed: int = 0, meshcat: bool = False, record: str | Path | None = None,
                 progress: bool = False, qp_solver: str | None = None) -> tuple[dict, ScenarioRun]:
    """Simulate a scripted scenario with the whole-body controller in the loop; returns (results, run).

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
    run = build_scenario(scenario, seed=seed, qp_solver=qp_solver, meshcat=session)
    station, script = run.station, run.script
    solver = station.controller.config.qp_solver
    x0 = initial_state(station.handles, seed)
    info = simulate(run.diagram, station, x0, duration, realtime=meshcat, progress=progress)
    run.context, run.simulator = info.pop("context"), info.pop("simulator")
    traj = run.trajectory = logged_trajectories(station, run.context)
    results = {
        "scenario": scenario.name, "robot": robot_name, "seed": seed, "duration_s": duration, "qp_solver": solver,
        "fell": bool(info["fell"]), "fall_time_s": info.get("fall_time_s"),
        "sim_time_s": info["sim_time_s"], "wall_time_s": info["wall_time_s"], "rtf": info["rtf"],
        "qp": qp_stats(station.wbc_system, station.controller),
        "tracking_rms": tracking_metrics(station, traj, script, scenario.settle_s),
        "foot_slip_max_m": foot_slip(traj),
        **locomotion_metrics(station, traj, script, scenario.settle_s),
        "command_events": {"nonfinite": station.controller.sanitize.nonfinite_events,
                           "clamped": station.controller.sanitize.clamp_events},
        "pushes": [{"t": p.t, "duration": p.duration, "force": list(p.force)} for p in scenario.pushes],
    }
    if session is not None and record:
        results["record"] = str(session.save(record))
    return results, run
