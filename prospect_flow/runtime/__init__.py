"""The spectroscopy-agnostic runtime: node API, topic machinery, clocks, buses (Zenoh, in-process),
MCAP recorder/reader/salvage, replay + verify, process supervision.

It imports nothing of spectra, kinematics, planning, drivers, the sim, the rig or the apps
(tests/test_layers.py checks the import graph)."""
