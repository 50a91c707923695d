#!/usr/bin/env python3
"""A PID position controller for the servo_sim loop, written only against its topic contract
(docs/controller.md): rclpy and sensor_msgs, no servo_sim imports.

Replace the built-in controller with it:

    experiment full_kp30 --node p_controller="python3 examples/pid_controller.py"
    ros2 run servo_sim plant ... & python3 examples/pid_controller.py --ros-args -p ki:=20.0

Inputs ``reference`` (position[0] = theta_i [rad]) and ``measured_joint_states``
(position[0] = measured load angle [rad]); output ``controller_command`` (effort[0] = u_c
[V]), stamped with the tick it answers.  The law (e = K_i theta_i - K_T theta_meas [V]):

    I_k = I_{k-1} + K_I Ts e_k                                    backward Euler
    D_k = T_f/(T_f+Ts) D_{k-1} + K_D/(T_f+Ts) (y_k - y_{k-1}),    y = -K_T theta_meas
    u_k = K_P e_k + I_k + D_k, clamped to +-output_limit; while clamped and the error pushes
    further out, I_k stays at I_{k-1} (anti-windup)
"""

from __future__ import annotations

import sys

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rcl_interfaces.msg import SetParametersResult
from sensor_msgs.msg import JointState

#: the loop's QoS: reliable, transient local, keep last 1000 (a late joiner gets the start)
LOOP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: parameter -> default; the names of servo_sim's p_controller, so its files apply as they are
GAINS = {'kp': 10.0, 'input_gain': 4.0, 'feedback_gain': 4.0, 'ki': 0.0, 'kd': 0.0,
         'derivative_filter': 0.0, 'output_limit': 0.0}


class Pid:
    """The control law, one call per tick (no ROS in here)."""

    def __init__(self, gains: dict[str, float], ts: float) -> None:
        self.gains, self.ts = dict(gains), ts
        self.integral = self.derivative = 0.0
        self.last: float | None = None

    def update(self, reference: float, measured: float) -> float:
        """u_c [V] from theta_i and theta_meas [rad]."""
        g = self.gains
        error = g['input_gain'] * reference - g['feedback_gain'] * measured
        last, self.last = self.last, measured
        # y_k - y_{k-1} with y = -K_T theta_meas (0 at the first tick)
        step = 0.0 if last is None else g['feedback_gain'] * (last - measured)
        tf = g['derivative_filter']
        self.derivative = (tf / (tf + self.ts) * self.derivative
                           + g['kd'] / (tf + self.ts) * step)
        integral = self.integral + g['ki'] * self.ts * error
        u = g['kp'] * error + integral + self.derivative
        limit = g['output_limit']
        if limit and abs(u) > limit:
            if error * u > 0.0:
                integral = self.integral
                u = g['kp'] * error + integral + self.derivative
            u = max(-limit, min(limit, u))
        self.integral = integral
        return u


class PidController(Node):
    """Lockstep: one command per tick, once both inputs of that stamp are in; realtime: one
    per measurement, with the newest reference."""

    def __init__(self) -> None:
        super().__init__('p_controller')
        for name, default in GAINS.items():
            self.declare_parameter(name, default)
        self.declare_parameter('rate_hz', 1000.0)
        self.declare_parameter('mode', 'lockstep')
        self.declare_parameter('joint_name', 'joint1')
        self.ts = round(1e9 / self.get_parameter('rate_hz').value) * 1e-9
        self.lockstep = self.get_parameter('mode').value == 'lockstep'
        self.joint = self.get_parameter('joint_name').value
        self.pid = Pid({n: self.get_parameter(n).value for n in GAINS}, self.ts)
        self.add_on_set_parameters_callback(self._on_set)
        self.pending: dict[int, dict[str, JointState]] = {}
        self.last_ns = -1
        self.latest_reference: JointState | None = None
        self.pub = self.create_publisher(JointState, 'controller_command', LOOP_QOS)
        self.create_subscription(JointState, 'measured_joint_states',
                                 lambda m: self._on_input('measured', m), LOOP_QOS)
        self.create_subscription(JointState, 'reference',
                                 lambda m: self._on_input('reference', m), LOOP_QOS)

    def _on_set(self, params: list) -> SetParametersResult:
        for p in params:
            if p.name in GAINS:
                value = p.value
                if not isinstance(value, float) or not value == value or (
                        p.name != 'kp' and value < 0.0):
                    return SetParametersResult(successful=False, reason=(
                        f'{p.name}: {value!r} is not allowed; expected a finite double'
                        f'{"" if p.name == "kp" else " >= 0"}'))
        for p in params:
            if p.name in GAINS:
                self.pid.gains[p.name] = p.value
        return SetParametersResult(successful=True)

    def _on_input(self, which: str, msg: JointState) -> None:
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        if not msg.position:
            self.get_logger().warn(f'{which}: no position[0]; dropped', throttle_duration_sec=1)
            return
        if not self.lockstep:
            if which == 'reference':
                self.latest_reference = msg
            elif self.latest_reference is not None:
                self._publish(msg.header.stamp, self.latest_reference.position[0],
                              msg.position[0])
            return
        if stamp == 0 and self.last_ns > 0:          # tick 0 again: a new run
            self.pid = Pid(self.pid.gains, self.ts)
            self.last_ns = -1
            self.pending = {s: m for s, m in self.pending.items() if s == 0}
        if stamp <= self.last_ns:                    # a tick already answered
            return
        inputs = self.pending.setdefault(stamp, {})
        inputs[which] = msg
        if len(inputs) < 2:
            return
        del self.pending[stamp]
        self.pending = {s: m for s, m in self.pending.items() if s > stamp}
        self.last_ns = stamp
        self._publish(msg.header.stamp, inputs['reference'].position[0],
                      inputs['measured'].position[0])

    def _publish(self, stamp, reference: float, measured: float) -> None:
        out = JointState()
        out.header.stamp = stamp
        out.name = [self.joint]
        out.effort = [self.pid.update(reference, measured)]
        self.pub.publish(out)


def main(args: list[str] | None = None) -> int:
    rclpy.init(args=args)
    node = None
    try:
        node = PidController()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv))
