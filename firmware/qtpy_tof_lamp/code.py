# PROSPECT ToF + lamp board firmware (CircuitPython 8+ on an Adafruit QT Py).
#
# Three VL53L4CD time-of-flight sensors behind a TCA9548A I2C multiplexer (channels 0, 1, 2) and
# the halogen lamps switched by a logic-level MOSFET on LAMP_PIN (high = lamps on). The host
# protocol (README.md beside this file) runs on the usb_cdc data channel that boot.py enables.
#
# Libraries (circup install adafruit_vl53l4cd adafruit_tca9548a): adafruit_vl53l4cd,
# adafruit_tca9548a, adafruit_bus_device.
#
# The protocol part (Board) only needs plain Python, so the host's tests run it on CPython with
# fake sensors; the hardware is touched only in main().

NAME = "prospect-tof-lamp"
PROTO = 1
FIRMWARE = "1.0.0"
N_SENSORS = 3
MUX_CHANNELS = (0, 1, 2)  # sensor i on TCA9548A channel MUX_CHANNELS[i]
TIMING_BUDGET_MS = 50  # per sensor; a RANGE takes about 3 x 50 ms
MAX_LINE = 128


def checksum(payload):
    x = 0
    for b in payload.encode("ascii"):
        x ^= b
    return f"{x:02X}"


def frame(payload):
    return (payload + "*" + checksum(payload) + "\n").encode("ascii")


def _onoff(on):
    return "on" if on else "off"


def _tag(tag):
    return "" if tag is None else " tag=" + tag


class Board:
    """The protocol state machine: ``handle(line)`` returns the reply line (bytes) for one command.

    ``lamp`` has a boolean ``value`` (True = MOSFET gate high = lamps on); each sensor is None
    (missing) or has ``measure()`` returning (distance_mm, status)."""

    def __init__(self, lamp, sensors):
        self.lamp = lamp
        self.sensors = list(sensors)
        self.seq = 0
        self.set_lamps(False)

    @property
    def lamps_on(self):
        return bool(self.lamp.value)

    def set_lamps(self, on):
        self.lamp.value = bool(on)

    def hello(self, tag=None):
        present = ",".join("0" if s is None else "1" for s in self.sensors)
        return frame(
            f"HELLO{_tag(tag)} name={NAME} proto={PROTO} fw={FIRMWARE} sensors={present} lamps={_onoff(self.lamps_on)}"
        )

    def error(self, tag, code, msg):
        return frame(f"ERR{_tag(tag)} code={code} msg={msg}")

    def ranges(self, tag):
        mm, status = [], []
        for i, sensor in enumerate(self.sensors):
            if sensor is None:
                mm.append("-")
                status.append("-")
                continue
            try:
                d, s = sensor.measure()
            except (OSError, RuntimeError) as e:  # I2C NACK, sensor timeout: report it as missing
                self.sensors[i] = None
                mm.append("-")
                status.append("-")
                print("sensor", i + 1, "lost:", e)
                continue
            mm.append(str(int(d)))
            status.append(str(int(s)))
        self.seq += 1
        return frame(
            f"RANGE{_tag(tag)} seq={self.seq} mm={','.join(mm)} status={','.join(status)} "
            f"lamps={_onoff(self.lamps_on)}"
        )

    def handle(self, line):
        words = line.strip().split()
        if not words:
            return None
        verb, args = words[0], words[1:]
        if verb == "LAMPS" and args and args[0] in ("ON", "OFF"):
            tag = args[1] if len(args) > 1 else None
            self.set_lamps(args[0] == "ON")
            return frame(f"ACK{_tag(tag)} lamps={_onoff(self.lamps_on)}")
        tag = args[0] if args else None
        if verb == "HELLO":
            return self.hello(tag)
        if verb == "RANGE":
            return self.ranges(tag)
        return self.error(tag, "unknown-command", "not a command: " + line.strip()[:40])


class VL53L4CDSensor:
    """One VL53L4CD on a multiplexer channel: single-shot ranging, distance in mm."""

    def __init__(self, channel):
        import adafruit_vl53l4cd

        self.dev = adafruit_vl53l4cd.VL53L4CD(channel)
        self.dev.inter_measurement = 0
        self.dev.timing_budget = TIMING_BUDGET_MS

    def measure(self):
        import time

        self.dev.start_ranging()
        deadline = time.monotonic() + 4 * TIMING_BUDGET_MS / 1000
        while not self.dev.data_ready:
            if time.monotonic() > deadline:
                self.dev.stop_ranging()
                raise RuntimeError("no data ready")
        self.dev.clear_interrupt()
        mm = round(self.dev.distance * 10)  # the library reports centimetres with 1 mm resolution
        status = self.dev.range_status
        self.dev.stop_ranging()
        return mm, status


def main():
    import adafruit_tca9548a
    import board
    import digitalio
    import usb_cdc

    lamp = digitalio.DigitalInOut(board.A0)  # LAMP_PIN: MOSFET gate, high = lamps on
    lamp.switch_to_output(value=False)
    i2c = board.STEMMA_I2C()
    mux = adafruit_tca9548a.TCA9548A(i2c)
    sensors = []
    for ch in MUX_CHANNELS:
        try:
            sensors.append(VL53L4CDSensor(mux[ch]))
        except (OSError, ValueError, RuntimeError) as e:
            print("no VL53L4CD on mux channel", ch, ":", e)
            sensors.append(None)
    dev = Board(lamp, sensors)
    port = usb_cdc.data
    port.timeout = 0.05
    was_connected = False
    buf = b""
    while True:
        if not port.connected:
            if was_connected:
                dev.set_lamps(False)  # host gone (cable, crash): never leave the lamps lit
            was_connected = False
            continue
        if not was_connected:
            port.write(dev.hello())
            was_connected = True
        chunk = port.read(port.in_waiting or 1)
        if not chunk:
            continue
        buf += chunk
        while b"\n" in buf:
            raw, buf = buf.split(b"\n", 1)
            try:
                reply = dev.handle(raw.decode("ascii"))
            except UnicodeError:
                reply = dev.error(None, "bad-line", "not ascii")
            if reply:
                port.write(reply)
        if len(buf) > MAX_LINE:
            port.write(dev.error(None, "line-too-long", f"dropped {len(buf)} bytes"))
            buf = b""


if __name__ == "__main__":
    main()
