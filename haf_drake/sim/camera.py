"""The head camera: an RgbdSensor on the robot's camera frame, rendered by VTK (EGL, headless)."""

from __future__ import annotations

import numpy as np
from pydrake.geometry import (
    ClippingRange,
    ColorRenderCamera,
    DepthRange,
    DepthRenderCamera,
    MakeRenderEngineVtk,
    RenderCameraCore,
    RenderEngineVtkParams,
)
from pydrake.math import RigidTransform
from pydrake.systems.sensors import CameraInfo, RgbdSensor

RENDERER = "head_vtk"


def add_head_camera(builder, handles, fps: float | None = None) -> RgbdSensor:
    """Add the head RGB-D camera (robot spec's camera frame: X right, Y down, Z forward)."""
    spec, plant, scene_graph = handles.robot.spec, handles.plant, handles.scene_graph
    if not scene_graph.HasRenderer(RENDERER):
        scene_graph.AddRenderer(RENDERER, MakeRenderEngineVtk(RenderEngineVtkParams()))
    cam = spec.camera
    info = CameraInfo(width=cam.width, height=cam.height, fov_y=np.deg2rad(cam.fov_y_deg))
    core = RenderCameraCore(RENDERER, info, ClippingRange(0.05, 20.0), RigidTransform())
    color = ColorRenderCamera(core, show_window=False)
    depth = DepthRenderCamera(core, DepthRange(0.06, 10.0))
    frame = plant.GetFrameByName(cam.frame, handles.instance)
    X_BC = frame.GetFixedPoseInBodyFrame()
    body_frame_id = plant.GetBodyFrameIdOrThrow(frame.body().index())
    if fps is None:
        sensor = RgbdSensor(body_frame_id, X_BC, color, depth)
    else:
        from pydrake.systems.sensors import RgbdSensorDiscrete

        sensor = RgbdSensorDiscrete(RgbdSensor(body_frame_id, X_BC, color, depth), 1.0 / fps)
    sensor = builder.AddSystem(sensor)
    sensor.set_name("head_camera")
    builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
    return sensor


def rgb_array(sensor, context) -> np.ndarray:
    """The current colour image as uint8 (H, W, 3)."""
    image = sensor.color_image_output_port().Eval(sensor.GetMyContextFromRoot(context))
    return np.array(image.data, copy=True)[:, :, :3]
