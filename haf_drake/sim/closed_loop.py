"""Scripted scenarios on the station: build the closed loop of a scenario, run it, score it."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Context, Diagram

from .metrics import foot_slip, locomotion_metrics, logged_trajectories, qp_stats, tracking_metrics
from .scenario import CommandScript, Scenario, load_scenario
from .sources import ScriptedCommandSource
from .station import Station, StationConfig, initial_state, make_station, simulate, with_command_source
from .viz import MeshcatSession


@dataclass
class ScenarioSummary:
    """What one scripted scenario run measured: the record of a simulation run (`to_json`: the
    result `haf-drake sim --json` writes). Tracking and QP figures are per-channel dicts."""

    scenario: str
    robot: str
    seed: int
    duration_s: float
    qp_solver: str
    fell: bool
    fall_time_s: float | None
    sim_time_s: float
    wall_time_s: float
    rtf: float
    qp: dict                                # solves, failures, tick timing (`metrics.qp_stats`)
    tracking_rms: dict                      # per command group (`metrics.tracking_metrics`)
    foot_slip_max_m: float
    distance_m: float                       # locomotion (`metrics.locomotion_metrics`) from here
    steps: int
    adjusted_steps: int
    final_yaw_deg: float
    clamped_steps: int
    velocity_tracking_rms: float | None
    yaw_tracking_rms: float | None
    mpc: dict
    command_events: dict                    # NaN or out-of-range commands met by the controller
    pushes: list = field(default_factory=list)
    stood_still_s: float | None = None      # standing after the last stop, when the run ends so
    final_stand_drift_m: float | None = None
    final_feet_moved_m: float | None = None
    record: str | None = None               # the Meshcat recording written, if one was asked for

    OPTIONAL = ("stood_still_s", "final_stand_drift_m", "final_feet_moved_m", "record")

    def to_json(self) -> dict:
        row = asdict(self)
        for key in self.OPTIONAL:
            if row[key] is None:
                del row[key]
        return row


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
    controller = replace(scenario.controller_settings, qp_solver=qp_solver or scenario.qp_solver)
    station = make_station(StationConfig(robot=scenario.robot, plant=scenario.plant, controller=controller,
                                         pushes=tuple(scenario.pushes)), meshcat=meshcat)
    script = CommandScript(scenario, station.layout, seed)
    diagram = with_command_source(station, ScriptedCommandSource(script, station.layout.dim))
    return ScenarioRun(scenario, diagram, station, script)


def run_scenario(scenario: Scenario | str, *, robot: str | None = None, duration: float | None = None,
                 seed: int = 0, meshcat: bool = False, record: str | Path | None = None,
                 progress: bool = False, qp_solver: str | None = None) -> tuple[ScenarioSummary, ScenarioRun]:
    """Simulate a scripted scenario with the whole-body controller in the loop; returns (summary, run).

    `qp_solver` (default: the scenario's, itself osqp by default) picks the whole-body QP's solver;
    `robot`, when given, must be the scenario's (its `robot:` field is never overridden)."""
    if isinstance(scenario, str):
        scenario = load_scenario(scenario, robot)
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
    results = ScenarioSummary(
        scenario=scenario.name, robot=robot_name, seed=seed, duration_s=duration, qp_solver=solver,
        fell=bool(info["fell"]), fall_time_s=info.get("fall_time_s"),
        sim_time_s=info["sim_time_s"], wall_time_s=info["wall_time_s"], rtf=info["rtf"],
        qp=qp_stats(station.wbc_system, station.controller),
        tracking_rms=tracking_metrics(station, traj, script, scenario.settle_s),
        foot_slip_max_m=foot_slip(traj),
        **locomotion_metrics(station, traj, script, scenario.settle_s),
        command_events={"nonfinite": station.controller.sanitize.nonfinite_events,
                        "clamped": station.controller.sanitize.clamp_events},
        pushes=[{"t": p.t, "duration": p.duration, "force": list(p.force)} for p in scenario.pushes],
        record=str(session.save(record)) if session is not None and record else None)
    return results, run
