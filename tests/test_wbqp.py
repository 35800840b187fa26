"""Whole-body QP on its own (no simulator): constraints hold, tasks converge, switches are smooth."""

import numpy as np
import pinocchio as pin
import pytest

from controllers.command import CommandLayout
from controllers.controller import ControllerConfig, WholeBodyController
from controllers.qp_solvers import installed_solvers
from controllers.wbqp import QpReferences, WholeBodyQP
from haf_drake.sim.robots import ROBOTS, controller_model, load_robot_spec


@pytest.fixture(scope="module")
def robot():
    spec = load_robot_spec("talos")
    return controller_model(spec)


@pytest.fixture(scope="module", params=sorted(ROBOTS))
def any_robot(request):
    """Every robot in the registry, for the properties that need no tuning (the weights are Talos's)."""
    return controller_model(load_robot_spec(request.param))


@pytest.fixture(params=installed_solvers())
def solver(request):
    """Every behaviour test of the QP runs against every installed solver."""
    return request.param


def standing_refs(robot, **kw):
    pin.framesForwardKinematics(robot.model, robot.data, robot.q_nominal)
    soles = [robot.frame_pose(f.sole_frame).translation for f in robot.spec.feet.values()]
    base_z = robot.frame_pose(robot.spec.base_body).translation[2]
    refs = QpReferences(com_xy=np.mean(soles, axis=0)[:2], pelvis_z=base_z, q_ref=robot.q_nominal[7:].copy(),
                        joint_w=np.zeros(robot.na))
    for k, v in kw.items():
        setattr(refs, k, v)
    return refs


def test_solution_satisfies_dynamics_friction_and_torque_limits(robot, solver):
    qp = WholeBodyQP(robot, solver=solver)
    rng = np.random.default_rng(0)
    q = robot.q_nominal.copy()
    q[7:] += 0.03 * rng.standard_normal(robot.na)
    v = 0.1 * rng.standard_normal(robot.nv)
    res = qp.solve(q, v, standing_refs(robot))
    assert res.ok, res.status
    robot.update(q, v)
    M, h = robot.data.M, robot.h
    Jc = np.vstack([np.vstack([robot.point_jacobian(f.sole_frame, np.array(p)) for p in robot.spec.foot_corners()])
                    for f in robot.spec.feet.values()])
    f = res.forces.reshape(-1)
    # Floating-base rows of the dynamics: no actuation there, only contact forces.
    base_residual = M[:6] @ res.ddq + h[:6] - Jc[:, :6].T @ f
    assert np.abs(base_residual).max() < 1e-2 * robot.mass
    mu = robot.spec.friction
    fx, fy, fz = res.forces.T
    # Constraints hold to the solver's tolerance: OSQP's eps 1e-4 (absolute + relative to the
    # 375 N corner bound) allows about 0.04 N; the exact solvers meet them to 1e-2 N.
    tol = 0.05 if solver == "osqp" else 1e-2
    assert np.all(fz >= -tol)
    assert np.all(np.abs(fx) <= mu * fz + tol) and np.all(np.abs(fy) <= mu * fz + tol)
    assert abs(fz.sum() - robot.mass * 9.81) < 0.1 * robot.mass * 9.81
    assert np.all(np.abs(res.tau) <= robot.torque_limit + 1e-9)
    assert np.all(np.isfinite(res.tau))


def integrate(robot, controller_step, q, v, ticks, dt=0.002):
    """Semi-implicit Euler on the QP's own accelerations (the feet stay put by construction)."""
    for _ in range(ticks):
        ddq = controller_step(q, v)
        v = v + dt * ddq
        q = pin.integrate(robot.model, q, dt * v)
    return q, v


def test_single_joint_task_converges(robot, solver):
    qp = WholeBodyQP(robot, solver=solver)
    head = robot.joint_index["head_2_joint"]
    target = robot.q_nominal[7:].copy()
    target[head] += 0.4
    weights = np.zeros(robot.na)
    weights[head] = 1.0
    refs = standing_refs(robot, q_ref=target, joint_w=weights)
    q, v = integrate(robot, lambda q, v: qp.solve(q, v, refs).ddq, robot.q_nominal.copy(), np.zeros(robot.nv), 750)
    assert abs(q[7 + head] - target[head]) < 2e-3
    assert qp.failures == 0


def test_contact_switch_ramps_forces_without_jumps(robot, solver):
    qp = WholeBodyQP(robot, solver=solver)
    pin.framesForwardKinematics(robot.model, robot.data, robot.q_nominal)
    left = robot.frame_pose(robot.spec.feet["left"].sole_frame).translation
    refs = standing_refs(robot, com_xy=left[:2].copy())
    q, v = integrate(robot, lambda q, v: qp.solve(q, v, refs).ddq, robot.q_nominal.copy(), np.zeros(robot.nv), 1000)
    weight = robot.mass * 9.81
    right_fz = []
    ramp_ticks = 50
    for k in range(ramp_ticks + 20):
        refs.force_scale["right"] = max(0.0, 1.0 - k / ramp_ticks)
        res = qp.solve(q, v, refs)
        assert res.ok
        right_fz.append(res.forces[4:, 2].sum())
        v = v + 0.002 * res.ddq
        q = pin.integrate(robot.model, q, 0.002 * v)
    right_fz = np.array(right_fz)
    assert right_fz[-1] < 1e-3 * weight                     # unloaded at the end of the ramp
    assert np.abs(np.diff(right_fz)).max() < 0.05 * weight  # no jump between ticks


def test_failure_keeps_a_safe_finite_output(any_robot, solver):
    robot = any_robot
    layout = CommandLayout.for_robot(robot)
    controller = WholeBodyController(robot, layout, ControllerConfig(qp_solver=solver))
    q, v = robot.q_nominal.copy(), np.zeros(robot.nv)
    tau_good = controller.step(q, v, layout.nominal)
    controller.qp.solver.limit_iterations(1)   # force a non-converged solve
    v_bad = v.copy()
    v_bad[6:] = 3.0
    tau = controller.step(q, v_bad, layout.nominal)
    assert controller.qp.failures >= 1
    assert np.all(np.isfinite(tau))
    assert np.all(np.abs(tau) <= robot.torque_limit)
    assert np.abs(tau - tau_good).max() <= 5.0 * 3.0 + 1e-6  # last good torque plus damping


def test_commands_are_sanitized(robot):
    layout = CommandLayout.for_robot(robot)
    controller = WholeBodyController(robot, layout)
    cmd = layout.nominal.copy()
    cmd[layout.index("pan")] = np.nan
    cmd[layout.index("left_4")] = 10.0
    clean = controller.sanitize(cmd)
    assert np.all(np.isfinite(clean))
    assert np.all(clean <= layout.high) and np.all(clean >= layout.low)
    assert clean[layout.index("pan")] == layout.nominal[layout.index("pan")]
    assert controller.sanitize.nonfinite_events == 1 and controller.sanitize.clamp_events == 1
    with pytest.raises(ValueError, match="channels"):
        controller.sanitize(np.zeros(3))


def test_solvers_agree_on_the_same_problem(robot):
    """The formulation does not know its solver: every installed solver finds the same torques."""
    rng = np.random.default_rng(1)
    q = robot.q_nominal.copy()
    q[7:] += 0.03 * rng.standard_normal(robot.na)
    v = 0.1 * rng.standard_normal(robot.nv)
    taus = {}
    for name in installed_solvers():
        qp = WholeBodyQP(robot, solver=name, solver_settings={"osqp": {"eps_abs": 1e-6, "eps_rel": 1e-6}}.get(name))
        res = qp.solve(q, v, standing_refs(robot))
        assert res.ok, (name, res.status)
        taus[name] = res.tau
    ref = taus.pop("osqp")
    for name, tau in taus.items():
        assert np.abs(tau - ref).max() < 0.05, name


def test_unknown_solver_lists_the_valid_ones(robot):
    with pytest.raises(ValueError, match="valid: osqp"):
        WholeBodyQP(robot, solver="gurobi")
