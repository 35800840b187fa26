"""Meshcat: a live view bound to localhost and standalone HTML replays of a simulation."""

from __future__ import annotations

from pathlib import Path

from pydrake.geometry import Meshcat, MeshcatParams, MeshcatVisualizer, MeshcatVisualizerParams, Role


class MeshcatSession:
    """One Meshcat server (localhost only) shown live and/or recorded to a replay file."""

    def __init__(self, live: bool = False, record: str | Path | None = None, publish_hz: float = 32.0):
        params = MeshcatParams()
        params.host = "localhost"
        self.meshcat = Meshcat(params)
        self.live, self.record = live, record
        self.publish_period = 1.0 / publish_hz
        self.visualizer = None
        self.meshcat.SetCameraPose([2.2, -2.4, 1.5], [0.0, 0.0, 0.75])  # a three-quarter view of the robot
        if live:
            print(f"Meshcat: {self.meshcat.web_url()}", flush=True)

    def add_to_builder(self, builder, scene_graph) -> None:
        vis = MeshcatVisualizerParams()
        vis.publish_period = self.publish_period
        vis.role = Role.kIllustration
        self.visualizer = MeshcatVisualizer.AddToBuilder(builder, scene_graph, self.meshcat, vis)

    def start(self, diagram, context) -> None:
        if self.record:
            self.visualizer.StartRecording(set_transforms_while_recording=self.live)

    def stop(self) -> None:
        if self.record:
            self.visualizer.StopRecording()
            self.visualizer.PublishRecording()

    def save(self, path: str | Path) -> Path:
        """Write the recorded animation as one standalone HTML file."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(self.meshcat.StaticHtml())
        return path
