#!/usr/bin/env bash
# The agent's results of the README (replica 48-53, keyframes, GT (re)initialisation) for one
# checkpoint, one torch thread each. ICP runs beside it with --with-icp.
# Usage: bash scripts/results_agent.sh [CHECKPOINT] [--with-icp]
# Needs ycbv-replica in the data folder: trackagent load replica --poses ../shared/data/ycbv/test_gt/0000{48..53}
set -euo pipefail
cd "$(dirname "$0")/.."
CK=${1:-data/checkpoints/trackagent_hybrid.pt}
TR="trackagent"; [ "${2:-}" = "--with-icp" ] && TR="icp,trackagent"
E="env OMP_NUM_THREADS=1 .venv/bin/trackagent eval --dataset ycbv-replica --scenes 48-53 --frames keyframes --checkpoint trackagent=$CK"
$E --trackers $TR --reinit every:30 --out runs/t1_every30
$E --trackers $TR --reinit every:1 --init-noise 5,20 --out runs/refine
$E --trackers trackagent --reinit auto:10,0.3,5,0.06 --out runs/auto
