"""Calibrator: raw dark/white captures -> median references; raw samples -> reflectance.

Joins by ids, never by arrival order: references are keyed by (scan id, integration time), and a
sample that arrives before its references is held until they are complete. A sample or reference
that cannot be calibrated (saturated, NaN, axis or integration time mismatch) is reported as a
NodeError with its code, and the node carries on.
"""

from __future__ import annotations

from dataclasses import dataclass

from prospect_flow import topics
from prospect_flow.errors import CalibrationError
from prospect_flow.messages import pb, repeated_array, set_repeated
from prospect_flow.runtime.config import Bound, check_settings, setting
from prospect_flow.runtime.node import Node
from prospect_flow.spectral import calibration as cal

_KINDS = {pb.SPECTRUM_DARK: cal.ReferenceKind.DARK, pb.SPECTRUM_WHITE: cal.ReferenceKind.WHITE}


@dataclass(frozen=True, slots=True)
class Params:
    captures: int = setting(cal.DEFAULT_CAPTURES, "a reference is the median of this many captures at the same "
                            "integration time (paper: 10)",
                            bound=Bound(1, 1000, why="the paper takes the median of 10"))

    def __post_init__(self) -> None:
        check_settings(self)


def raw_from_message(msg: pb.RawSpectrum) -> cal.RawSpectrum:
    return cal.RawSpectrum(
        counts=repeated_array(msg.counts),
        wavelengths_nm=repeated_array(msg.wavelengths_nm),
        integration_time_us=msg.integration_time_us,
        time_ns=msg.header.stamp_ns,
        acquisition_id=msg.header.acquisition_id,
        max_count=int(msg.max_count) if msg.max_count > 0 else None,
    )


class Calibrator(Node):
    name = "calibrator"
    description = "raw dark/white captures -> median references; raw samples -> reflectance"
    inputs = (topics.SPECTRUM_RAW.key,)
    outputs = (topics.SPECTRUM_REFERENCE.key, topics.SPECTRUM_CALIBRATED.key, topics.NODE_ERROR.key_for("calibrator"))
    Params = Params

    def __init__(self, ctx) -> None:
        super().__init__(ctx)
        self.captures: dict[tuple[str, int, int], list[pb.RawSpectrum]] = {}
        self.references: dict[tuple[str, int, int], tuple[pb.ReferenceSpectrum, cal.Reference]] = {}
        self.pending: dict[tuple[str, int], list[pb.RawSpectrum]] = {}

    def on_message(self, topic, msg: pb.RawSpectrum):
        key = (msg.header.scan_id, msg.integration_time_us)
        if msg.kind == pb.SPECTRUM_SAMPLE:
            self.pending.setdefault(key, []).append(msg)
            return self._flush(key)
        ref_key = (*key, msg.kind)
        if ref_key in self.references:
            return []  # extra captures after the reference is complete are ignored
        frames = self.captures.setdefault(ref_key, [])
        frames.append(msg)
        if len(frames) < self.params.captures:
            return []
        del self.captures[ref_key]
        last = frames[-1]
        ref_id = f"{last.header.scan_id}/{pb.SpectrumKind.Name(msg.kind).lower()}/{last.header.acquisition_id}"
        try:
            ref = cal.make_reference([raw_from_message(f) for f in frames], kind=_KINDS[msg.kind],
                                     reference_id=ref_id, min_captures=self.params.captures)
        except CalibrationError as e:
            return [self.error(pb.ERROR_REFERENCE_REFUSED, f"reference {ref_id} refused: {e}", last.header)]
        out = pb.ReferenceSpectrum(kind=msg.kind, reference_id=ref.reference_id,
                                   integration_time_us=ref.integration_time_us, captures=ref.capture_count)
        out.header.CopyFrom(last.header)
        set_repeated(out.median_counts, ref.spectrum)
        out.wavelengths_nm.extend(last.wavelengths_nm)
        self.references[ref_key] = (out, ref)
        return [(topics.SPECTRUM_REFERENCE.key, out), *self._flush(key)]

    def _flush(self, key: tuple[str, int]):
        dark = self.references.get((*key, pb.SPECTRUM_DARK))
        white = self.references.get((*key, pb.SPECTRUM_WHITE))
        if dark is None or white is None:
            return []
        return [self._calibrate(s, dark[1], white[1]) for s in self.pending.pop(key, [])]

    def _calibrate(self, sample: pb.RawSpectrum, dark: cal.Reference, white: cal.Reference):
        try:
            result = cal.calibrate(raw_from_message(sample), dark, white)
        except CalibrationError as e:
            return self.error(pb.ERROR_CALIBRATION_FAILED, str(e), sample.header)
        out = pb.CalibratedSpectrum(integration_time_us=result.integration_time_us, dark_id=result.dark_id,
                                    white_id=result.white_id)
        out.header.CopyFrom(sample.header)
        set_repeated(out.reflectance, result.reflectance)
        out.wavelengths_nm.extend(sample.wavelengths_nm)
        return topics.SPECTRUM_CALIBRATED.key, out
