"""The station: one function builds robot, scene, controller and camera; callers connect by port name."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from haf_drake.sim.station import Station, StationConfig, initial_state, make_station, simulate
from haf_drake.tasks.specs import load_task, sample_instance

ALWAYS_OUT = {"plant_state", "full_state", "contact_results", "actuation"}


def port_names(station: Station) -> tuple[set, set]:
    d = station.diagram
    return ({d.get_input_port(k).get_name() for k in range(d.num_input_ports())},
            {d.get_output_port(k).get_name() for k in range(d.num_output_ports())})


def driven(station: Station):
    """The outer diagram: the station and a held nominal command, connected by port name."""
    builder = DiagramBuilder()
    builder.AddSystem(station.diagram)
    source = builder.AddSystem(ConstantVectorSource(station.layout.nominal))
    builder.Connect(source.get_output_port(), station.diagram.GetInputPort("command"))
    return builder.Build()


def test_a_bare_station_exports_its_named_ports_and_runs_in_an_outer_diagram():
    station = make_station(StationConfig(robot="talos"))
    inputs, outputs = port_names(station)
    assert inputs == {"command"} and outputs == ALWAYS_OUT
    d, handles = station.diagram, station.handles
    assert d.GetInputPort("command").size() == station.layout.dim
    n_robot = handles.plant.num_multibody_states(handles.instance)
    assert d.GetOutputPort("plant_state").size() == n_robot == d.GetOutputPort("full_state").size()
    assert d.GetOutputPort("actuation").size() == handles.robot.na
    assert station.camera is None and station.objects == {} and station.meshcat is None

    diagram = driven(station)
    x0 = initial_state(handles, 0)
    info = simulate(diagram, station, x0, 0.05)
    assert not info["fell"] and info["sim_time_s"] == pytest.approx(0.05)
    context = info["context"]
    station_context = d.GetMyContextFromRoot(context)
    x = d.GetOutputPort("plant_state").Eval(station_context)
    np.testing.assert_array_equal(x, handles.plant.GetPositionsAndVelocities(
        handles.plant.GetMyContextFromRoot(context), handles.instance))
    contacts = d.GetOutputPort("contact_results").Eval(station_context)
    assert contacts.num_point_pair_contacts() > 0                   # standing on its soles
    assert len(station.wbc_system.tick_log) == 25                  # 500 Hz, t = 0 to 0.048 s
    assert station.command_log.FindLog(context).data().shape[0] == station.layout.dim


def test_a_task_station_holds_the_scene_and_the_head_camera():
    inst = sample_instance(load_task("toy_storage"), 0)
    station = make_station(StationConfig(robot="talos", objects=inst.scene_objects(), camera=True))
    _, outputs = port_names(station)
    assert outputs == ALWAYS_OUT | {"head_image"}
    d, plant = station.diagram, station.handles.plant
    assert list(station.objects) == list(inst.poses)
    free = [p for p in station.objects.values() if p.bodies]
    assert free and all(not inst.models[p.name].static for p in free)
    assert d.GetOutputPort("full_state").size() == plant.num_multibody_states() > \
        d.GetOutputPort("plant_state").size()
    # The free objects start where the instance puts them.
    diagram = driven(station)
    context = diagram.CreateDefaultContext()
    station.set_initial_state(context, initial_state(station.handles, 0))
    toy = free[0]
    X_WB = plant.EvalBodyPoseInWorld(plant.GetMyContextFromRoot(context), toy.bodies[0])
    np.testing.assert_allclose(X_WB.translation(), toy.X_WO.translation(), atol=1e-12)
    image = d.GetOutputPort("head_image").Eval(d.GetMyContextFromRoot(context))
    cam = station.handles.robot.spec.camera
    assert (image.width(), image.height()) == (cam.width, cam.height)


def test_a_g1_station_is_built_from_its_spec_and_sees_from_its_head():
    """G1 through the same station: 24 command channels (no head group), every actuated joint
    driven, and the camera fixed on its head link sees the scene (nothing is simulated)."""
    inst = sample_instance(load_task("toy_storage"), 0)
    station = make_station(StationConfig(robot="g1", objects=inst.scene_objects(), camera=True))
    d, handles = station.diagram, station.handles
    assert d.GetInputPort("command").size() == station.layout.dim == 24
    assert station.layout.spec.group_slices()["head"] == (5, 5)
    assert d.GetOutputPort("actuation").size() == handles.robot.na == handles.plant.num_actuators(handles.instance)
    context = driven(station).CreateDefaultContext()
    station.set_initial_state(context, initial_state(handles, 0))
    image = d.GetOutputPort("head_image").Eval(d.GetMyContextFromRoot(context))
    assert (image.width(), image.height()) == (128, 96)
    assert np.asarray(image.data)[..., :3].std() > 5            # the table in front, not a blank frame


def test_a_wrong_port_name_fails_naming_the_valid_ones():
    station = make_station(StationConfig(robot="talos"))
    with pytest.raises(RuntimeError, match=r"no.* input port named comand \(valid port names: command\)"):
        station.diagram.GetInputPort("comand")
    with pytest.raises(RuntimeError, match=r"output port named head_image \(valid port names: .*plant_state"):
        station.diagram.GetOutputPort("head_image")            # no camera asked for


def test_a_station_with_its_command_left_unconnected_refuses_to_run():
    station = make_station(StationConfig(robot="talos"))
    simulator = Simulator(station.diagram)
    with pytest.raises(RuntimeError, match="command.* is not connected"):
        simulator.AdvanceTo(0.01)
