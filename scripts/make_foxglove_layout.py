"""Write config/foxglove-layout.json (the Foxglove app layout for a scan) from viz.foxglove_live.layout_json."""

import json
import pathlib

from prospect_flow.viz.foxglove_live import layout_json

out = pathlib.Path(__file__).resolve().parents[1] / "config" / "foxglove-layout.json"
out.write_text(json.dumps(json.loads(layout_json()), indent=2, sort_keys=True) + "\n")
print(f"wrote {out}")
