#!/usr/bin/env bash
# run.sh: "start the main job" (README). Runs scripts/setup.sh, then start_service.
#
#   bash scripts/run.sh
#
# Until the FastAPI server exists, the main job renders a 36-view orbit of the bundled
# default dataset data/cthead.json to results/orbit/ and prints where the images are.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

DATASET=data/cthead.json
ORBIT_DIR=results/orbit

render_orbit() {
  [[ -x build/bin/swrender ]] || { echo "run: build/bin/swrender was not built" >&2; exit 1; }
  [[ -f $DATASET ]] || { echo "run: dataset $DATASET is missing" >&2; exit 1; }
  mkdir -p "$ORBIT_DIR"
  rm -f "$ORBIT_DIR"/*.png   # regenerated every run (git-ignored)
  echo "run: rendering a 36-view orbit of $DATASET"
  build/bin/swrender "$DATASET" --tf ct-bone --orbit 36 --size 512x512 --out "$ORBIT_DIR/cthead.png"
  local n
  n=$(find "$ORBIT_DIR" -maxdepth 1 -name '*.png' | wc -l)
  [[ $n -gt 0 ]] || { echo "run: swrender wrote no PNG to $ORBIT_DIR/" >&2; exit 1; }
  echo "run: $n PNG images in $ROOT/$ORBIT_DIR/"
}

# The main job. When the server lands, this becomes the one line that starts it and
# prints its URL.
start_service() { render_orbit; }

bash scripts/setup.sh
start_service
