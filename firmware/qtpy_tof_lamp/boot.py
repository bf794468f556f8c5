# CircuitPython boot.py: enable the second USB CDC channel ("data") for the host protocol, so the
# REPL and tracebacks on the console channel never mix into the protocol stream.
import usb_cdc

usb_cdc.enable(console=True, data=True)
