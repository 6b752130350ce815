#!/usr/bin/env bash
# The main job on the bundled example session (what `make demo` runs):
#   bash examples/demo.sh [HANDTRACK_EXECUTABLE] [OUT_DIR]
# defaults: .venv/bin/handtrack and out/. Tracks examples/session (30 frames of a waving right hand,
# synthetic Kinect v1 depth, with ground truth), renders the overlay video, evaluates the result
# against the ground truth and writes the HTML report and, where headless Chromium is installed (make system
# installs it), a screenshot of the report. Every output lands in OUT_DIR; reruns replace them.
set -euo pipefail

repo=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
ht=${1:-$repo/.venv/bin/handtrack}
out=${2:-out}

# HANDTRACK_EXECUTABLE and OUT_DIR are taken relative to where we were called from; then work from the repo.
if [[ $ht == */* ]]; then
  ht=$(cd "$(dirname "$ht")" && pwd)/$(basename "$ht")
else
  ht=$(command -v "$ht") || { echo "demo.sh: no executable '$1' (run 'make setup' first)" >&2; exit 2; }
fi
[[ -x $ht ]] || { echo "demo.sh: $ht is not executable (run 'make setup' first)" >&2; exit 2; }
mkdir -p "$out"
out=$(cd "$out" && pwd)
cd "$repo"

session=examples/session
[[ -f $session/session.json ]] || { echo "demo.sh: $session/session.json is missing (make example regenerates it)" >&2; exit 2; }

step() { printf '\n== %s\n' "$*"; }
start=$SECONDS

step "handtrack info $session"
"$ht" info "$session"

step "handtrack track $session -o $out/poses.h5 --overwrite"
"$ht" track "$session" -o "$out/poses.h5" --overwrite

step "handtrack render-overlay $session $out/poses.h5 -o $out/overlay.mp4 --keypoints"
"$ht" render-overlay "$session" "$out/poses.h5" -o "$out/overlay.mp4" --keypoints

step "handtrack evaluate $out/poses.h5 $session --plot $out/success.png"
"$ht" evaluate "$out/poses.h5" "$session" --plot "$out/success.png"

# The screenshot needs Chromium (handtrack looks for chromium, chromium-browser, google-chrome or $CHROMIUM).
shot=()
if [[ -n ${CHROMIUM:-} ]] || command -v chromium chromium-browser google-chrome google-chrome-stable >/dev/null 2>&1
then shot=(--screenshot "$out/report.png")
else rm -f "$out/report.png"; echo "demo.sh: no Chromium, so no screenshot of the report (apt-get install chromium)" >&2
fi
step "handtrack report $out/poses.h5 --session $session -o $out/report.html ${shot[*]}"
"$ht" report "$out/poses.h5" --session "$session" -o "$out/report.html" "${shot[@]}"

cat <<EOF

== demo done in $((SECONDS - start)) s; outputs in $out/
  poses.h5      tracked poses, 21 keypoints, scores, per-stage timings (formats.md 2)
  overlay.mp4   the model and its keypoint skeleton over the RGB frames (H.264, plays in browsers)
  success.png   success curve: fraction of frames whose largest keypoint error is within 0-80 mm
  report.html   one self-contained page: filmstrip, worst frames, errors, trajectories, timings, configuration
EOF
[[ ${#shot[@]} -eq 0 ]] || echo "  report.png    the top of report.html in headless Chromium, 1280 pixels wide"
