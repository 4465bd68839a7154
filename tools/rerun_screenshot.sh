#!/usr/bin/env bash
# A screenshot of the Rerun viewer on a recording of `mcaptools export --format rerun`, with no
# display: docs/rerun_day_sample.png was made with
#   ped-annotate sample_logs/day_foxglove.mcap /tmp/day.mcap
#   mcaptools export /tmp/day.mcap --format rerun --output /tmp/day.rrd
#   tools/rerun_screenshot.sh /tmp/day.rrd /tmp/shot.png /camera/front/image
#   convert /tmp/shot.png -crop 3200x1300+0+70 +repage -resize 1400x -colors 128 docs/rerun_day_sample.png
# Needs rerun-sdk (the rerun extra) and, from Debian, xvfb and mesa-vulkan-drivers (the GL
# renderer cannot draw a depth image there; lavapipe Vulkan can). The blueprint plays the log
# fast, so the shot is of its last frame.
set -euo pipefail
rrd=$1 shot=$2 camera=$3
blueprint=$(mktemp --suffix=.rbl)
python - "$blueprint" "$camera" <<'PY'
import sys

import rerun.blueprint as rrb

from mcaptools.export_rerun import ROOT, camera_entity
from mcaptools.sensors import Sensors

path, camera = sys.argv[1:]
entity = camera_entity(camera, Sensors({camera: None}, "lidar"))
rrb.Blueprint(
    rrb.Vertical(
        rrb.Spatial3DView(origin=ROOT, name="LiDAR, tracks and cameras"),
        rrb.Spatial2DView(origin=entity, name=camera),
    ),
    rrb.TimePanel(playback_speed=40.0),
    collapse_panels=True,
).save("mcaptools", path)
PY
XDG_RUNTIME_DIR=$(mktemp -d) xvfb-run -a -s "-screen 0 1600x900x24" \
  rerun --bind 127.0.0.1 --renderer vulkan --window-size 1600x900 --hide-welcome-screen \
  --screenshot-to "$shot" "$rrd" "$blueprint"
