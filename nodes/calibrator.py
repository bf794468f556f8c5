"""Calibrator: raw dark/white captures -> median references; raw samples -> reflectance.

Joins by ids, never by arrival order: references are keyed by (scan id, integration time), and a
sample that arrives before its references is held until they are complete.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from prospect_flow import topics
from prospect_flow.errors import CalibrationError
from prospect_flow.messages import pb, repeated_array, set_repeated
from prospect_flow.node import Node


@dataclass(frozen=True, slots=True)
class Params:
    captures: int = 10  # median over N captures at the same integration time (paper)


class Calibrator(Node):
    name = "calibrator"
    inputs = (topics.SPECTRUM_RAW.key,)
    outputs = (topics.SPECTRUM_REFERENCE.key, topics.SPECTRUM_CALIBRATED.key)
    Params = Params

    def __init__(self, ctx) -> None:
        super().__init__(ctx)
        self.captures: dict[tuple[str, int, int], list[pb.RawSpectrum]] = {}
        self.references: dict[tuple[str, int, int], pb.ReferenceSpectrum] = {}
        self.pending: dict[tuple[str, int], list[pb.RawSpectrum]] = {}

    def on_message(self, topic, msg: pb.RawSpectrum):
        key = (msg.header.scan_id, msg.integration_time_us)
        if msg.kind == pb.SPECTRUM_SAMPLE:
            self.pending.setdefault(key, []).append(msg)
            return self._flush(key)
        frames = self.captures.setdefault((*key, msg.kind), [])
        if (*key, msg.kind) in self.references:
            return []  # extra captures after the reference is complete are ignored
        frames.append(msg)
        if len(frames) < self.params.captures:
            return []
        ref = self._reference(frames, msg.kind)
        self.references[(*key, msg.kind)] = ref
        return [(topics.SPECTRUM_REFERENCE.key, ref), *self._flush(key)]

    def _reference(self, frames: list[pb.RawSpectrum], kind: int) -> pb.ReferenceSpectrum:
        stack = np.stack([repeated_array(f.counts) for f in frames])
        last = frames[-1]
        ref = pb.ReferenceSpectrum(
            kind=kind,
            integration_time_us=last.integration_time_us,
            captures=len(frames),
            reference_id=f"{last.header.scan_id}/{pb.SpectrumKind.Name(kind).lower()}/{last.header.acquisition_id}",
        )
        ref.header.CopyFrom(last.header)
        set_repeated(ref.median_counts, np.median(stack, axis=0))
        ref.wavelengths_nm.extend(last.wavelengths_nm)
        return ref

    def _flush(self, key: tuple[str, int]):
        dark = self.references.get((*key, pb.SPECTRUM_DARK))
        white = self.references.get((*key, pb.SPECTRUM_WHITE))
        if dark is None or white is None:
            return []
        out = [(topics.SPECTRUM_CALIBRATED.key, self._calibrate(s, dark, white)) for s in self.pending.pop(key, [])]
        return out

    def _calibrate(self, sample: pb.RawSpectrum, dark: pb.ReferenceSpectrum, white: pb.ReferenceSpectrum):
        if list(sample.wavelengths_nm) != list(dark.wavelengths_nm):
            raise CalibrationError(
                f"acquisition {sample.header.acquisition_id}: wavelength axis differs from references"
            )
        d = repeated_array(dark.median_counts)
        span = repeated_array(white.median_counts) - d
        if np.any(span <= 0):
            bad = np.flatnonzero(span <= 0)
            raise CalibrationError(f"white <= dark in {bad.size} band(s), first at index {bad[0]}")
        reflectance = (repeated_array(sample.counts) - d) / span  # S_cal = (S - D)/(L - D)
        out = pb.CalibratedSpectrum(
            integration_time_us=sample.integration_time_us, dark_id=dark.reference_id, white_id=white.reference_id
        )
        out.header.CopyFrom(sample.header)
        set_repeated(out.reflectance, reflectance)
        out.wavelengths_nm.extend(sample.wavelengths_nm)
        return out
