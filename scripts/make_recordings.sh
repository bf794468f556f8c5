#!/usr/bin/env bash
# Regenerate the committed recordings under recordings/ (see recordings/README.md).
set -euo pipefail
cd "$(dirname "$0")/.."
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
.venv/bin/prospect demo --out "$tmp/demo" --samples 12 --seed 3 >/dev/null
cp "$tmp/demo/demo.mcap" recordings/demo.mcap
for scene in checker slab boulder; do
  .venv/bin/prospect scan --scene "$scene" --voxel 0.05 --seed 0 --camera-scale 0.25 --out "$tmp/$scene" >/dev/null
  cp "$tmp/$scene/scan.mcap" "recordings/scan-$scene.mcap"
done
.venv/bin/python -m prospect_flow.apps.topic_table > docs/topics.md  # its sample counts come from scan-boulder
.venv/bin/python -m prospect_flow.apps.node_table > docs/nodes.md
ls -l recordings/*.mcap
