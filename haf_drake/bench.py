"""Benchmarks of the hot paths, each with a baseline measured side by side in the same run."""

from __future__ import annotations

import time

import numpy as np
import pinocchio as pin

from .plant import PlantConfig


def _stats(samples_s: list[float]) -> dict:
    a = np.asarray(samples_s) * 1e6
    return {"median_us": float(np.median(a)), "p99_us": float(np.percentile(a, 99)), "n": int(len(a))}


def recorded_controller_inputs(robot_name: str, scenario: str = "upper_body", duration: float = 4.0):
    """(q, v, command) seen by the controller at every tick of a real closed-loop run."""
    from .scenario import CommandScript, load_scenario
    from .sim import build_closed_loop, initial_state, simulate
    from .sources import ScriptedCommandSource

    sc = load_scenario(scenario)
    bundle = build_closed_loop(robot_name, lambda layout: ScriptedCommandSource(CommandScript(sc, layout), layout.dim))
    bundle.wbc_system.record_inputs = True
    simulate(bundle, initial_state(bundle.handles, 0), duration)
    return bundle.handles.robot, bundle.layout, bundle.wbc_system.inputs


def bench_wbc(robot_name: str = "talos", ticks: int = 2000, scenario: str = "upper_body") -> dict:
    """QP tick (model update, assembly, OSQP solve) vs Pinocchio's computeAllTerms on the same states.

    The states are those a closed-loop run of `scenario` fed to the controller, replayed in order
    through a fresh controller, so warm starts behave as in simulation.
    """
    from controllers.controller import WholeBodyController

    robot, layout, inputs = recorded_controller_inputs(robot_name, scenario, duration=ticks * 0.002)
    controller = WholeBodyController(robot, layout)
    controller.reset(inputs[0][0])
    tick, model, assembly, solve, cat, iters = [], [], [], [], [], []
    for q, v, cmd in inputs:
        t0 = time.perf_counter()
        controller.step(q, v, cmd)
        tick.append(time.perf_counter() - t0)
        r = controller.last_result
        model.append(r.t_model_us * 1e-6)
        assembly.append(r.t_assembly_us * 1e-6)
        solve.append(r.t_solve_us * 1e-6)
        iters.append(r.iterations)
        t1 = time.perf_counter()
        pin.computeAllTerms(robot.model, robot.data, q, v)
        cat.append(time.perf_counter() - t1)
    out = {
        "robot": robot_name, "states_from": f"closed-loop {scenario}", "qp_variables": controller.qp.n,
        "qp_constraints": controller.qp.m, "tick": _stats(tick), "model_update": _stats(model),
        "qp_assembly": _stats(assembly), "osqp_solve": _stats(solve),
        "osqp_iterations_median": float(np.median(iters)),
        "pinocchio_computeAllTerms": _stats(cat), "failures": controller.qp.failures,
    }
    out["ratio_tick_to_computeAllTerms"] = out["tick"]["median_us"] / out["pinocchio_computeAllTerms"]["median_us"]
    return out


def _pd_held_rtf(robot_name: str, duration: float, config: PlantConfig) -> dict:
    """The same plant standing on Drake's implicit joint PD (no whole-body controller)."""
    from pydrake.multibody.tree import JointActuatorIndex, PdControllerGains
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from .plant import add_robot_plant, finalize_robot_plant, nominal_state
    from .robots import load_robot_spec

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


def bench_sim(robot_name: str = "talos", duration: float = 5.0) -> dict:
    """Real-time factors of closed-loop standing and walking next to the same plant held by
    Drake's implicit joint PD, all in the same run."""
    from dataclasses import replace

    from .scenario import Scenario, load_scenario
    from .sim import run_scenario

    config = PlantConfig()
    pd = _pd_held_rtf(robot_name, duration, config)
    out = {"robot": robot_name, "sim_duration_s": duration, "time_step_s": config.time_step,
           "drake_joint_pd_standing": pd}
    for key, scenario in (("closed_loop_standing", Scenario(name="stand_bench", robot=robot_name, duration=duration)),
                          ("closed_loop_walking", replace(load_scenario("walk_forward"), robot=robot_name,
                                                          duration=duration + 1.0))):
        results, _ = run_scenario(scenario)
        out[key] = {"rtf": results["rtf"], "wall_time_s": results["wall_time_s"], "fell": results["fell"],
                    "qp_median_us": results["qp"].get("median_us"), "steps": results["steps"]}
        out[f"ratio_{key}_to_pd_rtf"] = results["rtf"] / pd["rtf"]
    return out


def bench_mpc(robot_name: str = "talos", duration: float = 8.0) -> dict:
    """LIPM MPC solve time while walking, next to the QP tick of the same closed-loop run."""
    from dataclasses import replace

    from .scenario import load_scenario
    from .sim import run_scenario

    results, bundle = run_scenario(replace(load_scenario("walk_forward"), robot=robot_name, duration=duration))
    mpc = bundle.controller.planner.mpc
    ms = np.asarray(mpc.solve_ms)
    tick_us = np.array([t[1] for t in bundle.wbc_system.tick_log])
    out = {"robot": robot_name, "scenario": "walk_forward", "horizon_s": mpc.N * mpc.dt, "samples": mpc.N,
           "variables": 2 * mpc.N, "constraints": mpc.N * mpc.m, "solves": int(len(ms)),
           "failures": int(mpc.failures), "fell": results["fell"],
           "mpc_solve": {"median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99))},
           "qp_tick": {"median_ms": float(np.median(tick_us)) / 1e3, "p99_ms": float(np.percentile(tick_us, 99)) / 1e3}}
    out["ratio_mpc_to_qp_tick"] = out["mpc_solve"]["median_ms"] / out["qp_tick"]["median_ms"]
    return out
