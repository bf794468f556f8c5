"""Spectrometer node: the scan document's [spectrometer] backend (Ocean Insight via seabreeze, or sim).

CaptureRequest -> `count` RawSpectrum at the requested integration time; a device fault is reported
on prospect/node/spectrometer/event. Dark and white references are whatever is under the probe when
they are requested (on the hardware the operator caps the fiber or shows the Spectralon tile).

    prospect node spectrometer --config scan.toml
"""

from __future__ import annotations

from prospect_flow import topics
from prospect_flow.nodes.devices import REFERENCE_COVERS, DeviceNode, Handlers, SpectrometerHandler


class SpectrometerNode(DeviceNode):
    name = "spectrometer"
    description = "the spectrometer of the document's [spectrometer] backend (Ocean Insight, or sim)"
    inputs = (topics.SPECTRUM_REQUEST.key,)
    outputs = (topics.SPECTRUM_RAW.key, topics.NODE_ERROR.key_for("spectrometer"))

    def bind(self) -> Handlers:
        operator = self.backend.place_reference  # an emulated rig's operator; on hardware, a person
        place = (lambda kind: operator(REFERENCE_COVERS[kind])) if operator is not None else None
        self.handler = SpectrometerHandler(self.backend.device, self.clock, place_reference=place)
        return {topics.SPECTRUM_REQUEST.key: self.handler.on_request}
