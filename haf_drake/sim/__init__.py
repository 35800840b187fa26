"""The simulated robot: Drake plant, controller LeafSystem, camera, Meshcat, scripted scenarios.

Modules:
    paths        where the models, the example-robot-data share folder and the local cache are.
    typed_yaml   scenario, task and object files loaded into schema dataclasses (yaml_load_typed).
    urdf_prep    the robot URDF as Drake needs it (primitive contact geometry, meshes as OBJ), cached.
    robots       robot names -> specs in models/, and their Pinocchio model.
    joint_map    the one place Drake and Pinocchio state layouts meet, by joint name.
    plant        the floating-base robot on a ground plane in a discrete MultibodyPlant (SAP).
    wbc_system   the whole-body controller as a LeafSystem: plant state + command in, actuation out.
    camera       the head RgbdSensor (VTK, headless EGL).
    contact_log  measured foot contact: force and centre of pressure per foot.
    viz          Meshcat on localhost: live view and standalone HTML replays.
    objects      primitive-geometry objects (furniture, free bodies, chains) built in the plant.
    sources      the scripted 20 Hz command stream; pushes on a body.
    station      the station: robot, scene, controller, loggers and camera in one Diagram with
                 named ports (command in; plant_state, full_state, contact_results, actuation,
                 head_image out); initial state, fall detection, simulate.
    scenario     scenario files: command scripts, pushes, plant and controller settings.
    metrics      scores of a run from its logs: tracking, foot slip, locomotion, QP timing.
    closed_loop  a scripted scenario on the station: build, simulate and score it.

Imports pydrake, controllers and nothing else of haf_drake (the lowest layer).
"""
