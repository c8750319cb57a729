#!/usr/bin/env bash
# run.sh: "start the main job" (README). Runs scripts/setup.sh, then start_service.
#
#   bash scripts/run.sh
#
# The main job is the render service: the FastAPI server (server/, `python -m app`) starts the
# MPI rank pool on the bundled data/ (cthead) and prints the URL of the viewer to open. Settings
# (host, port, ranks, folders, limits) come from SHEARWATER_* variables or a config file (README,
# "Service"). render_orbit (a 36-view orbit of data/cthead.json to results/orbit/) is kept for
# a quick offline check.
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

# The main job: uvicorn with the pool on data/; prints "Shearwater: open http://127.0.0.1:8000/".
start_service() {
  [[ -x build/bin/swpool ]] || { echo "run: build/bin/swpool was not built" >&2; exit 1; }
  [[ -f $DATASET ]] || { echo "run: dataset $DATASET is missing" >&2; exit 1; }
  PYTHONPATH="$ROOT/server" exec .venv/bin/python -m app
}

bash scripts/setup.sh
start_service
