"""Rerun views of recordings and, live, of the bus (rerun_view, rerun_live); the Foxglove bridge."""
