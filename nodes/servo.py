"""Servo node: the six platform servos of the scan document's [servo] backend (Dynamixel XL330 or sim).

ServoCommand (IK goals from the kinematics node) -> goals written, the move waited out, ServoState
(present ticks and angles, hardware errors). Goals outside the [stewart.servos] tick window are
refused by the driver before a byte is written and reported on prospect/node/servo/event; while
the e-stop is engaged every command is refused without touching the bus. Closing turns torque off.

    prospect node servo --config scan.toml
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from prospect_flow import topics
from prospect_flow.drivers.protocols import ServoBus
from prospect_flow.errors import DriverError
from prospect_flow.nodes.devices import DeviceNode, Handlers, ServoHandler
from prospect_flow.rig.config import SettleConfig


class PresentPositionSettle:
    """Waits for a move to end by polling Present Position (the ServoBus protocol has no read_moving()).

    Done when every servo is within `tolerance_ticks` of `goal`, or when none has moved more than that
    for `still_s` (dead-band, backlash or a load stopped it short); DriverError after `timeout_s`
    (the [servo.settle] section). `sleep` and `monotonic` are injectable for tests."""

    def __init__(
        self, bus: ServoBus, config: SettleConfig, *, sleep: Callable[[float], None] = time.sleep,
        monotonic: Callable[[], float] = time.monotonic,
    ) -> None:
        self.bus = bus
        c = config
        self.tolerance, self.still_s, self.poll_s, self.timeout_s = c.tolerance_ticks, c.still_s, c.poll_s, c.timeout_s
        self.sleep, self.monotonic = sleep, monotonic
        self.goal: np.ndarray | None = None  # the goal just written
        self.polls = 0

    def __call__(self) -> None:
        start = self.monotonic()
        anchor, still_since = self._read(), start
        while self.goal is None or np.any(np.abs(anchor - self.goal) > self.tolerance):
            if self.monotonic() - start > self.timeout_s:
                raise DriverError(
                    f"servos still moving {self.timeout_s:g} s after the command (present {anchor.tolist()}, goal "
                    f"{None if self.goal is None else self.goal.tolist()}): check the position gains and the load"
                )
            if self.poll_s > 0:
                self.sleep(self.poll_s)
            present, now = self._read(), self.monotonic()
            if np.any(np.abs(present - anchor) > self.tolerance):
                anchor, still_since = present, now
            elif now - still_since >= self.still_s:
                return

    def _read(self) -> np.ndarray:
        self.polls += 1
        return np.asarray(self.bus.read_present_ticks(), dtype=np.int64)


class ServoNode(DeviceNode):
    name = "servo"
    description = "the six platform servos of the document's [servo] backend (Dynamixel XL330, or sim)"
    inputs = (topics.SERVO_COMMAND.key, topics.ESTOP.key)
    outputs = (topics.SERVO_STATE.key, topics.NODE_ERROR.key_for("servo"))

    def bind(self) -> Handlers:
        bus, sim, cfg = self.backend.device, self.backend.sim, self.rig.servo
        self.settle: PresentPositionSettle | None = None
        if sim is not None:
            settle, to_angles = sim.wait_until_settled, sim.geometry.servos.to_angles
        else:
            self.settle = settle = PresentPositionSettle(bus, cfg.settle)
            to_angles = self.rig.stewart.servos.to_angles
        self.handler = ServoHandler(bus, self.clock, self.estop, to_angles=to_angles, settle=settle)
        return {topics.SERVO_COMMAND.key: self._command}

    def _command(self, cmd):
        if self.settle is not None:
            self.settle.goal = np.asarray(cmd.goal_ticks, dtype=np.int64)
        return self.handler.on_command(cmd)
