#!/usr/bin/env bash
# Screenshots of the rerun viewer for docs/visualisation.md, made as a user would see them:
# the viewer itself, under a virtual display with software rendering (Mesa's llvmpipe through Vulkan).
#   apt-get install -y xvfb xdotool mesa-vulkan-drivers libgl1-mesa-dri libegl1 libxkbcommon-x11-0
#   bash docs/tools/rerun_screenshots.sh            # ~2 min on 2 cores; writes docs/img/rerun_*.png
# Not part of the docs build: it needs those system packages and half a minute of viewer time per picture.
set -euo pipefail
cd "$(dirname "$0")/../.."
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
shot() {  # FILE.rrd OUT.png: the viewer at 1600x1000, the pointer parked in a corner (no hover tooltip)
    xvfb-run -a -s "-screen 0 1600x1000x24" bash -c "
        rerun '$1' --window-size 1600x1000 --screenshot-to '$2' > /dev/null 2>&1 &
        sleep 3; xdotool mousemove 0 0 || true; wait"
}
for policy in dp surge-cast; do
    plume-rl -q record "$policy" --scenario paper --episodes 2 --out "$tmp/$policy.rrd"
    shot "$tmp/$policy.rrd" "$tmp/$policy.png"
    name=${policy//-/_}
    python - "$tmp/$policy.png" "docs/img/rerun_$name.png" <<'PY'
import sys

import matplotlib.image as mpimg

a = mpimg.imread(sys.argv[1])  # drawn at 2x: halve it for the page
mpimg.imsave(sys.argv[2], ((a[0::2, 0::2] + a[1::2, 0::2] + a[0::2, 1::2] + a[1::2, 1::2]) / 4)[..., :3])
PY
    echo "wrote docs/img/rerun_$name.png"
done
