"""Plant builder: the floating-base robot on a ground plane, in a discrete MultibodyPlant (SAP)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.geometry import Box, ProximityProperties, SceneGraph
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import (
    AddMultibodyPlant,
    CoulombFriction,
    MultibodyPlant,
    MultibodyPlantConfig,
)
from pydrake.multibody.tree import JointActuatorIndex, ModelInstanceIndex, PdControllerGains
from pydrake.systems.framework import DiagramBuilder

from controllers.model import RobotModel
from controllers.robot_spec import RobotSpec

from .joint_map import StateMap
from .robots import controller_model
from .urdf_prep import prepare_urdf


@dataclass
class PlantConfig:
    """Simulation settings. Periods are powers of two in ms where it matters (drake#15021)."""

    time_step: float = 0.002
    contact_approximation: str = "lagged"   # SAP-family: sap | similar | lagged
    ground_friction: float = 1.0
    ground_stiffness: float = 2.0e5
    gripper_kp: float = 20.0      # Nm/rad; saturates at the joint's effort limit
    gripper_kd: float = 0.2       # Nm s/rad


@dataclass
class RobotHandles:
    plant: MultibodyPlant
    scene_graph: SceneGraph
    instance: ModelInstanceIndex
    robot: RobotModel
    state_map: StateMap
    urdf: str


def add_ground(plant: MultibodyPlant, config: PlantConfig) -> None:
    props = ProximityProperties()
    friction = CoulombFriction(config.ground_friction, config.ground_friction)
    props.AddProperty("material", "coulomb_friction", friction)
    props.AddProperty("material", "point_contact_stiffness", config.ground_stiffness)
    props.AddProperty("material", "hunt_crossley_dissipation", 0.01)
    # A thick box rather than a half space: same contact, and no deformable-contact warning.
    X_WG = RigidTransform([0.0, 0.0, -0.5])
    plant.RegisterCollisionGeometry(plant.world_body(), X_WG, Box(40.0, 40.0, 1.0), "ground_collision", props)
    plant.RegisterVisualGeometry(plant.world_body(), RigidTransform([0, 0, -0.005]), Box(40.0, 40.0, 0.01),
                                 "ground_visual", np.array([0.82, 0.82, 0.78, 1.0]))


def add_robot_plant(builder: DiagramBuilder, spec: RobotSpec, config: PlantConfig | None = None,
                    *, finalize: bool = True) -> RobotHandles:
    """Add plant + scene graph with the robot (free floating, held up only by contact) and ground."""
    config = config or PlantConfig()
    plant_config = MultibodyPlantConfig(time_step=config.time_step,
                                        discrete_contact_approximation=config.contact_approximation)
    plant, scene_graph = AddMultibodyPlant(plant_config, builder)
    urdf = str(prepare_urdf(spec))
    (instance,) = Parser(plant, scene_graph).AddModels(urdf)
    add_ground(plant, config)
    robot = controller_model(spec)
    # The grippers are position servos (Drake's implicit PD, clamped to the effort limit): a
    # closed command squeezes with the joint's full effort, whatever the object's width.
    gripper_joints = {g.joint for g in spec.grippers.values()}
    for k in range(plant.num_actuators()):  # (the per-instance index list is empty before Finalize)
        actuator = plant.get_mutable_joint_actuator(JointActuatorIndex(k))
        if actuator.joint().name() in gripper_joints:
            actuator.set_controller_gains(PdControllerGains(p=config.gripper_kp, d=config.gripper_kd))
    handles = RobotHandles(plant, scene_graph, instance, robot, None, urdf)  # type: ignore[arg-type]
    if finalize:
        finalize_robot_plant(handles)
    return handles


def finalize_robot_plant(handles: RobotHandles) -> None:
    handles.plant.Finalize()
    handles.state_map = StateMap(handles.plant, handles.robot, handles.instance)


def nominal_state(handles: RobotHandles) -> np.ndarray:
    """Drake state of the robot standing in its nominal posture, soles on the ground, at rest."""
    robot = handles.robot
    return handles.state_map.pin_to_drake(robot.q_nominal, np.zeros(robot.nv))
