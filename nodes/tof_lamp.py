"""ToF + lamp node: the QtPy board (three VL53L4CD, the lamp MOSFET) of the scan document's [tof_lamp] backend.

LampCommand -> LampState once the board acknowledged (and the filament warmed up, `lamp_warmup_s`);
ToFRequest -> ToFRanges. The lamps go off at once on an e-stop (and stay off until released), after
any fault, and when the node closes; each of those publishes an unsolicited LampState (command_id 0).

    prospect node tof_lamp --config scan.toml
"""

from __future__ import annotations

import time

from prospect_flow import topics
from prospect_flow.nodes.devices import DeviceNode, Handlers, ToFLampHandler
from prospect_flow.runtime.clock import NS_PER_S


def _sleep_ns(duration_ns: int) -> None:
    if duration_ns > 0:
        time.sleep(duration_ns / NS_PER_S)


class ToFLampNode(DeviceNode):
    name = "tof_lamp"
    description = "the QtPy board of the document's [tof_lamp] backend: three VL53L4CD ToF sensors, the lamps"
    inputs = (topics.LAMP_COMMAND.key, topics.TOF_REQUEST.key, topics.ESTOP.key)
    outputs = (topics.LAMP_STATE.key, topics.TOF_RANGES.key, topics.NODE_ERROR.key_for("tof_lamp"))

    def bind(self) -> Handlers:
        sim = self.backend.sim
        self.handler = ToFLampHandler(self.backend.device, self.clock, self.estop,
                                      warmup_s=self.rig.tof_lamp.lamp_warmup_s,
                                      wait=sim.wait if sim is not None else _sleep_ns)
        return {topics.LAMP_COMMAND.key: self.handler.on_lamp, topics.TOF_REQUEST.key: self.handler.on_request}

    def make_safe(self, request):
        return self.handler.lamps_off(request)
