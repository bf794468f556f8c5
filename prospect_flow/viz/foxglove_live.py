"""Foxglove live: the bus bridged to Foxglove's WebSocket protocol by the official foxglove-sdk server.

Every sample on the bridged key patterns goes out on a Foxglove channel named after its key, with its
protobuf schema (the FileDescriptorSet the MCAP recordings embed, so Foxglove decodes the project's
messages and shows the foxglove.* ones — PointCloud, FrameTransform, Pose — in its 3D panel with no
plugin). A catalogued key's channel takes the catalogue's schema (runtime.topics); a sample that does
not carry that schema is not forwarded, and counted. The server listens on loopback unless told
otherwise; a layout for the Foxglove app is config/foxglove-layout.json.
"""

from __future__ import annotations

import threading
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

from prospect_flow.errors import ConfigError, MessageError
from prospect_flow.messages import codec
from prospect_flow.runtime import topics as catalogue
from prospect_flow.runtime.bus.base import Envelope, LiveBus

__all__ = ["BridgeConfig", "FoxgloveBridge"]

DEFAULT_PORT = 8765  # Foxglove's own default


@dataclass(frozen=True, slots=True)
class BridgeConfig:
    host: str = "127.0.0.1"  # loopback unless configured otherwise
    port: int = DEFAULT_PORT  # 0: any free port (`FoxgloveBridge.port` says which)
    patterns: tuple[str, ...] = ("prospect/**",)
    name: str = "prospect_flow"


class FoxgloveBridge:
    """Bridge `bus` to a Foxglove WebSocket server. A context manager; `forwarded` and `refused` count
    samples per key."""

    def __init__(self, bus: LiveBus, config: BridgeConfig = BridgeConfig()) -> None:
        import foxglove

        if not 0 <= config.port <= 65535:
            raise ConfigError(f"foxglove: port must be in 0..65535, got {config.port}")
        self._fox = foxglove
        self.config = config
        self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(name=config.name, host=config.host, port=config.port,
                                                 context=self._context)
        except Exception as e:  # the SDK raises its own error type for a port in use or a bad host
            raise ConfigError(f"foxglove: cannot listen on {config.host}:{config.port}: {e}") from None
        self._channels: dict[str, object] = {}
        self._lock = threading.Lock()
        self.forwarded: Counter[str] = Counter()
        self.refused: Counter[str] = Counter()
        self._subs = [bus.subscribe(p, self._on_envelope) for p in config.patterns]

    @property
    def port(self) -> int:
        return int(self._server.port)

    @property
    def url(self) -> str:
        return f"ws://{self.config.host}:{self.port}"

    def __enter__(self) -> FoxgloveBridge:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _schema(self, env: Envelope) -> str | None:
        """The schema a key's channel carries: the catalogue's, else the sample's own (a foreign topic)."""
        try:
            return catalogue.lookup(env.topic).schema
        except MessageError:
            return env.schema or None

    def _channel(self, topic: str, schema: str):
        channel = self._channels.get(topic)
        if channel is None:
            fox = self._fox
            data = codec.schema_data(schema)
            channel = fox.Channel(topic, schema=fox.Schema(name=schema, encoding="protobuf", data=data),
                                  message_encoding="protobuf", context=self._context)
            self._channels[topic] = channel
        return channel

    def _on_envelope(self, env: Envelope) -> None:
        schema = self._schema(env)
        if schema is None or (env.schema and env.schema != schema):
            self.refused[env.topic] += 1  # garbage or a wrong type: never shown as the topic's data
            return
        try:
            with self._lock:
                channel = self._channel(env.topic, schema)
        except MessageError:
            self.refused[env.topic] += 1  # a schema this process does not know
            return
        channel.log(env.payload, log_time=env.stamp_ns if env.stamp_ns > 0 else None)
        self.forwarded[env.topic] += 1

    def subscribed(self, topic: str) -> bool:
        """Whether a client (a sink) takes `topic`'s channel now; False before the channel exists."""
        with self._lock:
            channel = self._channels.get(topic)
        return channel is not None and channel.has_sinks()

    def close(self) -> None:
        for s in self._subs:
            s.close()
        self._subs = []
        self._server.stop()


def run_bridge(config: BridgeConfig, *, zenoh, stop: threading.Event, on_ready=None, patterns: Sequence[str] = ()):
    """`prospect foxglove`: join the scan's Zenoh network and bridge it until `stop`."""
    from prospect_flow.runtime.bus.zenoh_bus import ZenohBus

    with ZenohBus(zenoh) as bus, FoxgloveBridge(bus, config) as bridge:
        if on_ready is not None:
            on_ready(bridge)
        stop.wait()
        bus.drain()
        return dict(bridge.forwarded), dict(bridge.refused)


def layout_json() -> str:
    """The Foxglove app layout for a scan (config/foxglove-layout.json, written by
    scripts/make_foxglove_layout.py; message paths name the bus keys as the bridge advertises them, no
    leading slash; receive time on the x axes): a 3D panel (frames, the depth and object clouds, the tool pose) beside
    the ToF ranges, the servo angles, the latest calibrated spectrum against wavelength and the scan's state."""
    import foxglove.layouts as fl

    from prospect_flow import topics

    def series(key: str, field: str, n: int, label: str) -> list:
        return [fl.PlotSeries(value=f"{key}.{field}[{i}]", label=f"{label} {i}", enabled=True) for i in range(n)]

    three_d = fl.ThreeDeePanel(title="rig", config=fl.ThreeDeeConfig(
        follow_tf="base", topics={
            f"{topics.OBJECT_CLOUD.key}": fl.BaseRendererPointCloudTopicSettings(visible=False, point_size=3),
            f"{topics.SPECTRAL_POINTS.key}": fl.BaseRendererPointCloudTopicSettings(
                visible=True, point_size=4, color_mode="rgba-fields"),
            f"{topics.CAMERA_POINTS.key}": fl.BaseRendererPointCloudTopicSettings(visible=False, point_size=2),
            f"{topics.ARM_POSE.key}": fl.BaseRendererPoseTopicSettings(visible=True, type="axis", axis_scale=0.5),
        }))
    tof = fl.PlotPanel(title="ToF ranges (m)", config=fl.PlotConfig(
        paths=series(topics.TOF_RANGES.key, "distance_m", 3, "sensor"), show_legend=True))
    servos = fl.PlotPanel(title="servo angles (rad)", config=fl.PlotConfig(
        paths=series(topics.SERVO_STATE.key, "present_rad", 6, "servo"), show_legend=True))
    spectrum = fl.PlotPanel(title="calibrated spectrum (reflectance vs nm)", config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=f"{topics.SPECTRUM_CALIBRATED.key}.reflectance", label="reflectance",
                             enabled=True)],
        x_axis_val="currentCustom",
        x_axis_path=fl.PlotXAxisPath(value=f"{topics.SPECTRUM_CALIBRATED.key}.wavelengths_nm", enabled=True),
        x_axis_label="wavelength (nm)"))
    state = fl.StateTransitionsPanel(title="scan state", config=fl.StateTransitionsConfig(
        paths=[fl.StateTransitionsSeries(value=f"{topics.SCAN_PROGRESS.key}.state", label="state")]))
    column = fl.SplitContainer(direction="column", items=[fl.SplitItem(content=p) for p in (tof, servos, spectrum,
                                                                                              state)])
    root = fl.SplitContainer(direction="row", items=[fl.SplitItem(proportion=3, content=three_d),
                                                     fl.SplitItem(proportion=2, content=column)])
    return fl.Layout(content=root).to_json()
