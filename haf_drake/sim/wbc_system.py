"""The whole-body controller as a Drake LeafSystem: plant state + command in, actuation out."""

from __future__ import annotations

import time

import numpy as np
from pydrake.systems.framework import LeafSystem

from controllers.controller import WholeBodyController

from .joint_map import StateMap


class WholeBodyControllerSystem(LeafSystem):
    """Runs `WholeBodyController.step` every `period` s (500 Hz default) as a discrete update.

    Args:
        controller: the pydrake-free whole-body controller.
        state_map: Drake <-> Pinocchio mapping of the controlled robot.
        period: control period in seconds.

    Ports:
        input  `robot_state`: the robot instance's Drake state [q; v].
        input  `command`: the whole-body command vector (robot spec layout).
        output `actuation`: joint torques in the instance's actuator order (zero-order hold).
        output `servo_desired_state`: [q_des; v_des] in actuator order for the plant's
            PD-controlled actuators (the grippers); Drake ignores the other entries.
    """

    def __init__(self, controller: WholeBodyController, state_map: StateMap, period: float = 0.002):
        super().__init__()
        self.controller = controller
        self.state_map = state_map
        self.period = period
        n_state = state_map.nq_drake + state_map.nv_drake
        self.state_port = self.DeclareVectorInputPort("robot_state", n_state)
        self.command_port = self.DeclareVectorInputPort("command", controller.layout.dim)
        na = controller.robot.na
        self._u = self.DeclareDiscreteState(na)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclareStateOutputPort("actuation", self._u)
        servo0 = np.concatenate([state_map.pin_torque_to_actuation(controller.servo_targets()), np.zeros(na)])
        self._servo = self.DeclareDiscreteState(servo0)
        self.servo_port = self.DeclareStateOutputPort("servo_desired_state", self._servo)
        self.tick_log: list[tuple[float, float, float, float, bool]] = []  # t, model, assembly, solve (us), ok
        self._servo_version = -1       # controller.commands_accepted when the servo state was last set
        self.record_inputs = False
        self.inputs: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # (q, v, command) per tick

    def _update(self, context, discrete_state) -> None:
        x = self.state_port.Eval(context)
        cmd = self.command_port.Eval(context)
        q, v = self.state_map.drake_to_pin(x)
        if self.record_inputs:
            self.inputs.append((q.copy(), v.copy(), np.array(cmd, copy=True)))
        t0 = time.perf_counter()
        tau = self.controller.step(q, v, cmd, context.get_time())
        wall = (time.perf_counter() - t0) * 1e6
        r = self.controller.last_result
        self.tick_log.append((context.get_time(), wall, r.t_model_us, r.t_assembly_us, r.t_solve_us, r.ok))
        discrete_state.set_value(self._u, self.state_map.pin_torque_to_actuation(tau))
        if self.controller.commands_accepted != self._servo_version:   # servo targets change at 20 Hz
            self._servo_version = self.controller.commands_accepted
            q_servo = self.state_map.pin_torque_to_actuation(self.controller.servo_targets())
            discrete_state.set_value(self._servo, np.concatenate([q_servo, np.zeros_like(q_servo)]))
