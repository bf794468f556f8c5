"""MCAP recording: writer, live recorder, reader, salvage/recover and info."""

from prospect_flow.runtime.recording.reader import Recorded, RecordingReader
from prospect_flow.runtime.recording.recorder import RecordConfig, Recorder
from prospect_flow.runtime.recording.tools import RecordingInfo, info, recover
from prospect_flow.runtime.recording.writer import McapWriter

__all__ = ["McapWriter", "RecordConfig", "Recorded", "Recorder", "RecordingInfo", "RecordingReader", "info", "recover"]
