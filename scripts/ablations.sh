#!/usr/bin/env bash
# The learning-benchmark ablation (network switches) and the fusion ablation (Table-2 analog) of
# the README: every variant trained with the same short schedule (1 epoch x 20 batches x 32
# trajectories = 64,000 agent steps), one torch thread, sharing the scene cache of the main run.
# Usage: bash scripts/ablations.sh [learning|fusion|all]
set -euo pipefail
cd "$(dirname "$0")/.."
T=".venv/bin/trackagent train --camera-paths ../shared/data/ycbv/train_camera_paths --cache runs/pool_cache \
   --epochs 1 --batches-per-epoch 20 --threads 1"
what=${1:-all}
if [ "$what" = learning ] || [ "$what" = all ]; then
  $T --out runs/abl_pointnet --encoder pointnet --widths 64,128,256 --segment-points 256 --model-points 256 --shared-trunk
  if [ -n "${ANCHOR:-}" ]; then  # ReAgent's 5-layer encoder: > 25 min for the 20 batches on one core
    $T --out runs/abl_pointnet_anchor --encoder pointnet --widths 64,128,256,512,1024 --segment-points 256 --model-points 256 \
       --separate-trunks --linear-last-layer
  fi
  $T --out runs/abl_geo_nogn --gn-iterations 0 --model-grid 0
  $T --out runs/abl_geo_gn --model-grid 0
  $T --out runs/abl_geo_gn_grid
fi
if [ "$what" = fusion ] || [ "$what" = all ]; then
  for f in ${FUSIONS:-reg ref early late}; do $T --out runs/abl_fusion_$f --fusion $f; done
fi
