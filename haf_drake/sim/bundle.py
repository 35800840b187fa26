"""`SimBundle`: what a study needs from a built closed-loop diagram (`closed_loop.build_closed_loop`)."""

from __future__ import annotations

from dataclasses import dataclass, field

from pydrake.systems.framework import Diagram
from pydrake.systems.primitives import VectorLogSink

from controllers.command import CommandLayout
from controllers.controller import WholeBodyController

from .contact_log import FootContactLogger
from .plant import RobotHandles
from .viz import MeshcatSession
from .wbc_system import WholeBodyControllerSystem


@dataclass
class SimBundle:
    """Everything a study needs from a built closed-loop diagram."""

    diagram: Diagram
    handles: RobotHandles
    controller: WholeBodyController
    wbc_system: WholeBodyControllerSystem
    layout: CommandLayout
    state_log: VectorLogSink
    command_log: VectorLogSink
    contact_log: FootContactLogger
    meshcat: MeshcatSession | None = None
    camera: object | None = None
    extras: dict = field(default_factory=dict)
