"""Drake and Pinocchio describe the same robot, for every robot in the registry: mass matrix,
bias terms and frame poses agree, every commanded joint is actuated, the finger followers are
coupled, and the command layout is what the spec says."""

import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest
from pydrake.systems.framework import DiagramBuilder

from controllers.command import CommandLayout
from haf_drake.sim.plant import add_robot_plant
from haf_drake.sim.robots import ROBOTS, load_robot_spec

# Per robot: command dimension, head channels, coupled finger followers (6 per hand on both).
FACTS = {"talos": {"dim": 25, "head": 2, "couplers": 12}, "g1": {"dim": 24, "head": 0, "couplers": 12}}


@pytest.fixture(scope="module", params=sorted(ROBOTS))
def handles(request):
    builder = DiagramBuilder()
    return add_robot_plant(builder, load_robot_spec(request.param))


def random_state(robot, rng):
    q = pin.randomConfiguration(robot.model, -np.ones(robot.nq), np.ones(robot.nq))
    q[3:7] = pin.Quaternion(pin.SE3.Random().rotation).coeffs()
    q[7:] = rng.uniform(robot.q_min, robot.q_max)
    return q, rng.standard_normal(robot.nv)


def velocity_map(smap, q):
    """T with v_drake = T v_pin (a linear map at fixed q)."""
    T = np.zeros((smap.nv_drake, smap.robot.nv))
    for k in range(smap.robot.nv):
        e = np.zeros(smap.robot.nv)
        e[k] = 1.0
        T[:, k] = smap.pin_to_drake(q, e)[smap.nq_drake:]
    return T


def test_state_round_trip(handles):
    rng = np.random.default_rng(1)
    smap = handles.state_map
    for _ in range(5):
        q, v = random_state(handles.robot, rng)
        q2, v2 = smap.drake_to_pin(smap.pin_to_drake(q, v))
        assert np.allclose(q, q2) and np.allclose(v, v2)


def test_actuation_map_is_a_permutation_by_name(handles):
    smap, plant = handles.state_map, handles.plant
    tau = np.arange(handles.robot.na, dtype=float)
    u = smap.pin_torque_to_actuation(tau)
    for k, idx in enumerate(plant.GetJointActuatorIndices(handles.instance)):
        name = plant.get_joint_actuator(idx).joint().name()
        assert u[k] == tau[handles.robot.joint_index[name]]
    assert np.array_equal(smap.actuation_to_pin_torque(u), tau)


def test_dynamics_and_frames_agree(handles):
    plant, robot, smap = handles.plant, handles.robot, handles.state_map
    context = plant.CreateDefaultContext()
    rng = np.random.default_rng(0)
    for _ in range(5):
        q, v = random_state(robot, rng)
        plant.SetPositionsAndVelocities(context, smap.pin_to_drake(q, v))
        T = velocity_map(smap, q)
        M_drake = plant.CalcMassMatrix(context)
        pin.crba(robot.model, robot.data, q)
        M_pin = np.triu(robot.data.M) + np.triu(robot.data.M, 1).T
        assert np.allclose(T.T @ M_drake @ T, M_pin, atol=1e-9)
        # Bias: Drake's C v - tau_g, plus M_d Tdot v_pin (the base velocity frame rotates).
        C_d = plant.CalcBiasTerm(context) - plant.CalcGravityGeneralizedForces(context)
        R = pin.Quaternion(q[3:7]).matrix()
        Tdot_v = np.zeros(smap.nv_drake)
        b = smap.base_v0
        Tdot_v[b + 3:b + 6] = R @ np.cross(v[3:6], v[0:3])
        nle_from_drake = T.T @ (C_d + M_drake @ Tdot_v)
        nle_pin = pin.nonLinearEffects(robot.model, robot.data, q, v)
        assert np.allclose(nle_from_drake, nle_pin, atol=1e-8)
        pin.framesForwardKinematics(robot.model, robot.data, q)
        for name in [robot.spec.camera.frame, robot.spec.torso_body, *robot.spec.hands.values(),
                     *(f.sole_frame for f in robot.spec.feet.values()),
                     *(g.frame for g in robot.spec.grippers.values() if g.frame), *robot.spec.frames]:
            X_WF = plant.GetFrameByName(name).CalcPoseInWorld(context)
            assert np.allclose(X_WF.GetAsMatrix4(), robot.data.oMf[robot.model.getFrameId(name)].homogeneous, atol=1e-9)


def test_every_commanded_joint_is_actuated_and_every_follower_coupled(handles):
    plant, spec = handles.plant, handles.robot.spec
    actuated = {plant.get_joint_actuator(k).joint().name() for k in plant.GetJointActuatorIndices(handles.instance)}
    commanded = {c.joint for c in spec.channels if c.joint} | {spec.grippers[c.gripper].joint
                                                               for c in spec.channels if c.gripper}
    assert commanded <= actuated, sorted(commanded - actuated)
    followers = {j.get("name") for j in ET.parse(handles.urdf).getroot().iter("joint") if j.find("mimic") is not None}
    assert {f for g in spec.grippers.values() for f in g.synergy} <= followers
    assert plant.num_constraints() == len(followers) == FACTS[spec.name]["couplers"]
    assert not followers & actuated


def test_command_layout_and_frames_follow_the_spec(handles):
    robot, spec = handles.robot, handles.robot.spec
    layout = CommandLayout.for_robot(robot)
    head = spec.group_slices()["head"]
    assert layout.dim == FACTS[spec.name]["dim"] and head[1] - head[0] == FACTS[spec.name]["head"]
    for name in spec.frames:
        assert robot.model.existFrame(name) and handles.plant.HasFrameNamed(name, handles.instance), name
    # Every joint channel's nominal is the spec's posture, not its range's middle.
    assert all(c.joint in spec.nominal_posture for c in spec.channels if c.joint)


def test_urdf_cache_key_reads_the_whole_source(tmp_path):
    """Two URDFs that differ only past their first kilobytes get different prepared files."""
    from haf_drake.sim.urdf_prep import cache_key

    spec = load_robot_spec("talos")
    head = "<robot name='r'>" + " " * 10_000
    a, b = tmp_path / "a.urdf", tmp_path / "b.urdf"
    a.write_text(head + "<link name='x'/></robot>")
    b.write_text(head + "<link name='y'/></robot>")
    assert cache_key(a, spec, True, "drake") != cache_key(b, spec, True, "drake")
    assert cache_key(a, spec, True, "drake") == cache_key(a, spec, True, "drake")
    assert cache_key(a, spec, True, "drake") != cache_key(a, spec, True, "pinocchio")


@pytest.mark.parametrize("name", sorted(ROBOTS))
def test_a_closed_grip_moves_every_finger_with_its_driver(name):
    """Gravity off, the gripper servos told to close: each driver reaches its closed angle within
    a second and every follower sits at its multiple of its driver's angle."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.primitives import ConstantVectorSource

    from haf_drake.sim.plant import finalize_robot_plant, nominal_state

    spec = load_robot_spec(name)
    builder = DiagramBuilder()
    handles = add_robot_plant(builder, spec, finalize=False)
    plant = handles.plant
    plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, 0.0])
    finalize_robot_plant(handles)
    actuated = [plant.get_joint_actuator(k).joint() for k in plant.GetJointActuatorIndices(handles.instance)]
    closed = {g.joint: g.closed for g in spec.grippers.values()}
    desired = np.concatenate([[closed.get(j.name(), 0.0) for j in actuated], np.zeros(len(actuated))])
    for port, value in ((plant.get_actuation_input_port(handles.instance), np.zeros(len(actuated))),
                        (plant.get_desired_state_input_port(handles.instance), desired)):
        builder.Connect(builder.AddSystem(ConstantVectorSource(value)).get_output_port(), port)
    simulator = Simulator(builder.Build())
    context = plant.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    plant.SetPositionsAndVelocities(context, handles.instance, nominal_state(handles))   # soles on the ground
    simulator.AdvanceTo(1.0)
    joints = [plant.get_joint(k) for k in plant.GetJointIndices(handles.instance)]
    angle = {j.name(): j.get_angle(context) for j in joints if j.num_positions() == 1}
    for driver, target in closed.items():
        assert abs(angle[driver] - target) < 0.1, (driver, angle[driver])
    for joint in ET.parse(handles.urdf).getroot().iter("joint"):
        mimic = joint.find("mimic")
        if mimic is not None:
            expected = float(mimic.get("multiplier", 1)) * angle[mimic.get("joint")] + float(mimic.get("offset", 0))
            assert abs(angle[joint.get("name")] - expected) < 1e-3, joint.get("name")
