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
    scenario     scenario files: command scripts, pushes, plant and controller settings.
    sources      the scripted 20 Hz command stream and pushes on a body.
    bundle       SimBundle: what a study needs from a built closed-loop diagram.
    metrics      scores of a run from its logs: tracking, foot slip, locomotion, QP timing.
    closed_loop  build, simulate and score the closed loop of a scenario; fall detection.

Imports pydrake, controllers and nothing else of haf_drake (the lowest layer).
"""
