"""Benchmarks of the hot paths, each with a baseline measured side by side in the same run."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pinocchio as pin

from ..experiments.report import print_rows
from ..sim.plant import PlantConfig


def _stats(samples_s: list[float]) -> dict:
    a = np.asarray(samples_s) * 1e6
    return {"median_us": float(np.median(a)), "p99_us": float(np.percentile(a, 99)), "n": int(len(a))}


def recorded_controller_inputs(robot_name: str, scenario: str = "upper_body", duration: float = 4.0):
    """(q, v, command) seen by the controller at every tick of a real closed-loop run."""
    from ..sim.scenario import CommandScript, load_scenario
    from ..sim.sources import ScriptedCommandSource
    from ..sim.station import StationConfig, initial_state, make_station, simulate, with_command_source

    sc = load_scenario(scenario, robot_name)
    station = make_station(StationConfig(robot=robot_name, controller=sc.controller))
    diagram = with_command_source(station, ScriptedCommandSource(CommandScript(sc, station.layout), station.layout.dim))
    station.wbc_system.record_inputs = True
    simulate(diagram, station, initial_state(station.handles, 0), duration)
    return station.handles.robot, station.layout, station.wbc_system.inputs


def _replay(robot, layout, inputs, solver: str) -> dict:
    """Replay recorded controller inputs in order through a fresh controller (warm starts as in
    simulation); per-tick wall time and its split."""
    from dataclasses import replace

    from controllers.controller import WholeBodyController

    from ..sim.robots import controller_config

    controller = WholeBodyController(robot, layout, replace(controller_config(robot.spec.name), qp_solver=solver))
    controller.reset(inputs[0][0])
    tick, model, assembly, solve, iters = [], [], [], [], []
    for k, (q, v, cmd) in enumerate(inputs):
        t0 = time.perf_counter()
        controller.step(q, v, cmd, k * controller.config.dt)
        tick.append(time.perf_counter() - t0)
        r = controller.last_result
        model.append(r.t_model_us * 1e-6)
        assembly.append(r.t_assembly_us * 1e-6)
        solve.append(r.t_solve_us * 1e-6)
        iters.append(r.iterations)
    return {"tick": tick, "model_update": model, "qp_assembly": assembly, "qp_solve": solve, "iterations": iters,
            "failures": controller.qp.failures, "n": controller.qp.n, "m": controller.qp.m}


def tsid_anchor_tick(tsid_python: str, script: str | None = None) -> dict:
    """Run the TSID anchor (its own virtual environment) once; its median tick and solve in us."""
    import re
    import subprocess

    from ..sim.paths import REPO_ROOT

    script = Path(script) if script else REPO_ROOT.parent / "shared" / "anchors" / "tsid_talos_tick.py"
    if not script.is_file():
        raise FileNotFoundError(f"--tsid-script: no TSID anchor script at {script}")
    if not Path(tsid_python).is_file():
        raise FileNotFoundError(f"--tsid-python: no Python interpreter at {tsid_python}")
    site = subprocess.run([tsid_python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          check=True, capture_output=True, text=True).stdout.strip()
    env = dict(os.environ, ERD_ROBOTS=str(Path(site) / "cmeel.prefix" / "share" / "example-robot-data" / "robots"))
    out = subprocess.run([tsid_python, str(script)], check=True, capture_output=True, text=True, env=env,
                         timeout=300).stdout
    m = re.search(r"TSID tick median us ([0-9.]+) p99 ([0-9.]+) solve median ([0-9.]+)", out)
    if m is None:
        raise RuntimeError(f"the TSID anchor printed no tick line:\n{out}")
    return {"tick_median_us": float(m.group(1)), "tick_p99_us": float(m.group(2)),
            "solve_median_us": float(m.group(3))}


def bench_wbc(robot_name: str = "talos", ticks: int = 2000, scenario: str = "upper_body",
              solvers: list[str] | None = None, rounds: int = 3, tsid_python: str | None = None,
              tsid_script: str | None = None) -> dict:
    """QP tick (model update, assembly, solve) per solver vs Pinocchio's computeAllTerms on the same
    states and, when `tsid_python` is given, vs TSID's C++ tick measured right before and after.

    The states are those a closed-loop run of `scenario` fed to the controller, replayed in order
    through a fresh controller per solver, `rounds` times in turn so that load drifts hit all alike.
    """
    from controllers.qp_solvers import installed_solvers

    solvers = solvers or installed_solvers()
    robot, layout, inputs = recorded_controller_inputs(robot_name, scenario, duration=ticks * 0.002)
    tsid_before = tsid_anchor_tick(tsid_python, tsid_script) if tsid_python else None
    runs: dict[str, list[dict]] = {name: [] for name in solvers}
    for _ in range(rounds):
        for name in solvers:
            runs[name].append(_replay(robot, layout, inputs, name))
    cat = []
    for q, v, _ in inputs:
        t1 = time.perf_counter()
        pin.computeAllTerms(robot.model, robot.data, q, v)
        cat.append(time.perf_counter() - t1)
    tsid_after = tsid_anchor_tick(tsid_python, tsid_script) if tsid_python else None
    first = runs[solvers[0]][0]
    out = {"robot": robot_name, "states_from": f"closed-loop {scenario}", "ticks": len(inputs), "rounds": rounds,
           "qp_variables": first["n"], "qp_constraint_rows": first["m"],
           "pinocchio_computeAllTerms": _stats(cat), "solvers": {}}
    for name, rs in runs.items():
        cat_all = {k: [x for r in rs for x in r[k]] for k in ("tick", "model_update", "qp_assembly", "qp_solve")}
        row = {k: _stats(v) for k, v in cat_all.items()}
        row["iterations_median"] = float(np.median([i for r in rs for i in r["iterations"]]))
        row["failures"] = int(sum(r["failures"] for r in rs))
        row["ratio_tick_to_computeAllTerms"] = row["tick"]["median_us"] / out["pinocchio_computeAllTerms"]["median_us"]
        out["solvers"][name] = row
    if tsid_python:
        tsid_tick = 0.5 * (tsid_before["tick_median_us"] + tsid_after["tick_median_us"])
        out["tsid"] = {"before": tsid_before, "after": tsid_after, "tick_median_us": tsid_tick}
        for name, row in out["solvers"].items():
            row["ratio_tick_to_tsid"] = row["tick"]["median_us"] / tsid_tick
    return out


def recorded_qps(robot_name: str = "talos", scenarios=("upper_body", "walk_forward"), duration: float = 4.0):
    """The QPs (copies of every array) that the default controller solved in closed-loop runs."""
    from controllers.controller import WholeBodyController

    captured, pattern = {}, None
    for scenario in scenarios:
        robot, layout, inputs = recorded_controller_inputs(robot_name, scenario, duration=duration)
        controller = WholeBodyController(robot, layout)
        solve, probs = controller.qp.solver.solve, []

        def grab(prob, solve=solve, probs=probs):
            probs.append([a.copy() for a in (prob.H, prob.g, prob.A, prob.l, prob.u, prob.lb, prob.ub)])
            return solve(prob)

        controller.qp.solver.solve = grab
        for k, (q, v, cmd) in enumerate(inputs):
            controller.step(q, v, cmd, k * controller.config.dt)
        captured[scenario] = probs
        pattern = controller.qp.prob, controller.qp.r_tau
    return captured, pattern


# Settings compared by `bench qp`: the defaults before the speed-up, then the candidates measured.
OSQP_CANDIDATES = {
    "eps 1e-4, checks every 10, rho auto (before)": dict(check_termination=10, adaptive_rho_interval=0),
    "eps 1e-4, checks every 5, rho every 5 (default)": dict(),
    "eps 1e-4, checks every 5, rho every 10": dict(adaptive_rho_interval=10),
    "eps 1e-3, checks every 5, rho auto": dict(eps_abs=1e-3, eps_rel=1e-3, adaptive_rho_interval=0),
    "eps 1e-3, checks every 5, rho every 5": dict(eps_abs=1e-3, eps_rel=1e-3),
    "eps 1e-4, checks every 5, rho every 5, scaling 10": dict(scaling=10),
    "eps 1e-4, checks every 5, fixed rho 0.1": dict(adaptive_rho=False, rho=0.1),
    "eps 1e-4, checks every 5, rho every 5, polished": dict(polishing=True),
}


def bench_qp(robot_name: str = "talos", duration: float = 3.0) -> dict:
    """Solvers and OSQP settings on the QPs of closed-loop runs (standing with upper-body motion,
    walking): time per solve, iterations, and the torque error against DAQP solved tightly."""
    from controllers.qp_solvers import QpProblem, installed_solvers, make_solver

    captured, (proto, r_tau) = recorded_qps(robot_name, duration=duration)
    variants = [(f"osqp: {label}", "osqp", st) for label, st in OSQP_CANDIDATES.items()]
    variants += [(name, name, {}) for name in installed_solvers() if name != "osqp"]
    out = {"robot": robot_name, "scenarios": list(captured), "qps_per_scenario": len(next(iter(captured.values()))),
           "reference": "daqp, primal_tol 1e-9", "variants": {}}
    for scenario, probs in captured.items():
        prob = QpProblem(*[a.copy() for a in probs[0]], proto.H_mask, proto.A_mask, proto.bounded)
        solvers = [make_solver("daqp", primal_tol=1e-9)] + [make_solver(name, **st) for _, name, st in variants]
        for s in solvers:
            s.setup(prob)
        n = len(probs)
        times, iters = np.zeros((n, len(solvers))), np.zeros((n, len(solvers)))
        taus, ok = np.full((n, len(solvers), r_tau.stop - r_tau.start), np.nan), np.zeros((n, len(solvers)), bool)
        for i, arrays in enumerate(probs):
            for dst, src in zip((prob.H, prob.g, prob.A, prob.l, prob.u, prob.lb, prob.ub), arrays):
                dst[...] = src
            for j, s in enumerate(solvers):       # interleaved: load drifts hit every variant alike
                t0 = time.perf_counter()
                sol = s.solve(prob)
                times[i, j] = time.perf_counter() - t0
                iters[i, j], ok[i, j] = sol.iterations, sol.ok
                if sol.ok:
                    taus[i, j] = prob.A[r_tau] @ sol.x
        for j, (label, _, _) in enumerate(variants, start=1):
            err = np.abs(taus[:, j] - taus[:, 0]).max(axis=1)
            row = out["variants"].setdefault(label, {})
            row[scenario] = {"solve": _stats(times[:, j]), "iterations_median": float(np.median(iters[:, j])),
                             "failures": int((~ok[:, j]).sum()),
                             "torque_error_median_Nm": float(np.nanmedian(err)),
                             "torque_error_p99_Nm": float(np.nanpercentile(err, 99))}
    return out


def _pd_held_rtf(robot_name: str, duration: float, config: PlantConfig) -> dict:
    """The same plant standing on Drake's implicit joint PD (no whole-body controller)."""
    from pydrake.multibody.tree import JointActuatorIndex, PdControllerGains
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from ..sim.plant import add_robot_plant, finalize_robot_plant, nominal_state
    from ..sim.robots import load_robot_spec

    builder = DiagramBuilder()
    handles = add_robot_plant(builder, load_robot_spec(robot_name), config, finalize=False)
    plant = handles.plant
    for k in range(plant.num_actuators()):  # (the per-instance index list is empty before Finalize)
        act = plant.get_mutable_joint_actuator(JointActuatorIndex(k))
        kp = 5000.0 if act.joint().name().startswith("leg_") else 500.0
        act.set_controller_gains(PdControllerGains(p=kp, d=0.02 * kp))
    finalize_robot_plant(handles)
    x0 = nominal_state(handles)
    nq = plant.num_positions(handles.instance)
    # Desired state: actuated joints at nominal, zero velocity (in actuator order).
    q0, _ = x0[:nq], x0[nq:]
    desired = []
    for idx in plant.GetJointActuatorIndices(handles.instance):
        j = plant.get_joint_actuator(idx).joint()
        desired.append(q0[j.position_start()])
    desired = np.concatenate([desired, np.zeros(len(desired))])
    src = builder.AddSystem(ConstantVectorSource(desired))
    builder.Connect(src.get_output_port(), plant.get_desired_state_input_port(handles.instance))
    zero = builder.AddSystem(ConstantVectorSource(np.zeros(plant.num_actuators())))
    builder.Connect(zero.get_output_port(), plant.get_actuation_input_port(handles.instance))
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    plant.SetPositionsAndVelocities(plant.GetMyMutableContextFromRoot(ctx), handles.instance, x0)
    sim.Initialize()
    t0 = time.perf_counter()
    sim.AdvanceTo(duration)
    wall = time.perf_counter() - t0
    z = plant.GetPositions(plant.GetMyContextFromRoot(ctx), handles.instance)[handles.state_map.base_q0 + 6]
    return {"rtf": duration / wall, "wall_time_s": wall, "pelvis_z_end_m": float(z)}


def bench_sim(robot_name: str = "talos", duration: float = 5.0, solvers: list[str] | None = None) -> dict:
    """Real-time factors of closed-loop standing and walking per QP solver, next to the same plant
    held by Drake's implicit joint PD, all in the same run (the PD baseline before and after)."""
    from dataclasses import replace

    from controllers.qp_solvers import installed_solvers

    from ..sim.closed_loop import run_scenario
    from ..sim.scenario import Scenario, load_scenario

    solvers = solvers or installed_solvers()
    config = PlantConfig()
    pd_before = _pd_held_rtf(robot_name, duration, config)
    out = {"robot": robot_name, "sim_duration_s": duration, "time_step_s": config.time_step, "solvers": {}}
    scenarios = (("standing", Scenario(name="stand_bench", robot=robot_name, duration=duration)),
                 ("walking", replace(load_scenario("walk_forward", robot_name), duration=duration + 1.0)))
    for name in solvers:
        row = out["solvers"][name] = {}
        for key, scenario in scenarios:
            results, _ = run_scenario(scenario, qp_solver=name)
            row[key] = {"rtf": results.rtf, "wall_time_s": results.wall_time_s, "fell": results.fell,
                        "qp_median_us": results.qp.get("median_us"), "steps": results.steps}
    pd_after = _pd_held_rtf(robot_name, duration, config)
    pd_rtf = 0.5 * (pd_before["rtf"] + pd_after["rtf"])
    out["drake_joint_pd_standing"] = {"before": pd_before, "after": pd_after, "rtf": pd_rtf}
    for row in out["solvers"].values():
        for key, _ in scenarios:
            row[key]["ratio_to_pd_rtf"] = row[key]["rtf"] / pd_rtf
    return out


def bench_mpc(robot_name: str = "talos", duration: float = 8.0) -> dict:
    """LIPM MPC solve time while walking, next to the QP tick of the same closed-loop run."""
    from dataclasses import replace

    from ..sim.closed_loop import run_scenario
    from ..sim.scenario import load_scenario

    results, run = run_scenario(replace(load_scenario("walk_forward", robot_name), duration=duration))
    mpc = run.station.controller.planner.mpc
    ms = np.asarray(mpc.solve_ms)
    tick_us = np.array([t[1] for t in run.station.wbc_system.tick_log])
    out = {"robot": robot_name, "scenario": "walk_forward", "horizon_s": mpc.N * mpc.dt, "samples": mpc.N,
           "variables": 2 * mpc.N, "constraints": mpc.N * mpc.m, "solves": int(len(ms)),
           "failures": int(mpc.failures), "fell": results.fell,
           "mpc_solve": {"median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99))},
           "qp_tick": {"median_ms": float(np.median(tick_us)) / 1e3, "p99_ms": float(np.percentile(tick_us, 99)) / 1e3}}
    out["ratio_mpc_to_qp_tick"] = out["mpc_solve"]["median_ms"] / out["qp_tick"]["median_ms"]
    return out


# -- tables ---------------------------------------------------------------------------------
def print_wbc(r: dict) -> None:
    rows = []
    for name, row in r["solvers"].items():
        rows.append({"solver": name, "tick_us": row["tick"]["median_us"], "p99_us": row["tick"]["p99_us"],
                     "model_us": row["model_update"]["median_us"], "assembly_us": row["qp_assembly"]["median_us"],
                     "solve_us": row["qp_solve"]["median_us"], "iterations": row["iterations_median"],
                     "failures": row["failures"], "x_computeAllTerms": row["ratio_tick_to_computeAllTerms"],
                     "x_tsid": row.get("ratio_tick_to_tsid")})
    cols = ["solver", "tick_us", "p99_us", "model_us", "assembly_us", "solve_us", "iterations", "failures",
            "x_computeAllTerms"] + (["x_tsid"] if "tsid" in r else [])
    print_rows(rows, cols, title=f"whole-body QP tick ({r['robot']}, {r['qp_variables']} variables, "
                                 f"{r['ticks']} ticks of {r['states_from']} x {r['rounds']} rounds; medians)")
    print(f"Pinocchio computeAllTerms: {r['pinocchio_computeAllTerms']['median_us']:.1f} us")
    if "tsid" in r:
        t = r["tsid"]
        print(f"TSID (C++, eiquadprog): {t['before']['tick_median_us']:.1f} us before, "
              f"{t['after']['tick_median_us']:.1f} us after (solve {t['before']['solve_median_us']:.1f} us)")


def print_qp(r: dict) -> None:
    rows = []
    for label, per in r["variants"].items():
        for scenario, row in per.items():
            rows.append({"variant": label, "states": scenario, "solve_us": row["solve"]["median_us"],
                         "p99_us": row["solve"]["p99_us"], "iterations": row["iterations_median"],
                         "failures": row["failures"], "tau_err_med_Nm": row["torque_error_median_Nm"],
                         "tau_err_p99_Nm": row["torque_error_p99_Nm"]})
    print_rows(rows, ["variant", "states", "solve_us", "p99_us", "iterations", "failures", "tau_err_med_Nm",
                      "tau_err_p99_Nm"], title=f"QP solve on recorded closed-loop QPs ({r['qps_per_scenario']} per "
                                               f"run; torque error against {r['reference']})")


def print_sim(r: dict) -> None:
    rows = []
    for name, row in r["solvers"].items():
        for key in ("standing", "walking"):
            rows.append({"solver": name, "run": key, "rtf": row[key]["rtf"], "x_pd_only": row[key]["ratio_to_pd_rtf"],
                         "qp_median_us": row[key]["qp_median_us"], "fell": row[key]["fell"]})
    print_rows(rows, ["solver", "run", "rtf", "x_pd_only", "qp_median_us", "fell"],
               title=f"closed-loop real-time factor ({r['robot']}, {r['sim_duration_s']} s standing, "
                     f"{r['sim_duration_s'] + 1:.0f} s walking)")
    pd = r["drake_joint_pd_standing"]
    print(f"same plant on Drake's joint PD alone: RTF {pd['before']['rtf']:.2f} before, {pd['after']['rtf']:.2f} after")
