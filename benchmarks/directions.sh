#!/usr/bin/env bash
# Pushes from every direction while walking: push_walking (0.04 m/s), one 0.1 s push on the
# torso in mid-swing of step 6 (phases 0.3-0.6), toward the stance foot, the swing side,
# forward and backward, COM velocity changes of 0.1-0.8 m/s in 0.05 m/s steps (force =
# delta_v x 33.96 kg / 0.1 s, rounded to the newton), for regeneration off, the paper's method
# and the always-feasible one, the last also with its sagittal stepping
# (regeneration.sagittal_deviation = "step") and with a new plan allowed while the last one
# blends in (regeneration.wait_for_blend = false); and, to tell what the estimate costs, the
# sagittal stepping and regeneration off again with the Kalman filter in place of the paper's
# estimator (estimator.method = "kalman"). Results in $RUNS/directions/ (results.parquet,
# envelope.png, envelope.md; RUNS=results for the ones that ship); benchmarks/results_pages.py makes the
# Results page's "Every direction" table from them. 1680 cells: ~9 min on 2 cores.
set -euo pipefail
cd "$(dirname "$0")/.."
G=${GAITREGEN:-.venv/bin/gaitregen}
RUNS=${RUNS:-runs}
JOBS=${JOBS:-2}
FORCES=34,51,68,85,102,119,136,153,170,187,204,221,238,255,272   # [N]: 0.10-0.80 m/s
"$G" sweep experiments/push_walking.toml --set duration=13 --set push.0.body=torso \
    --grid push.0.direction=stance,swing,forward,backward --grid push.0.phase=0.3:0.6:0.1 \
    --grid "push.0.force=$FORCES" \
    --variant off=controller.regeneration=false \
    --variant kryczka2015=controller.regeneration=true,regeneration.method=kryczka2015 \
    --variant kryczka2015_sole=controller.regeneration=true,regeneration.method=kryczka2015_sole \
    --variant kryczka2015_sole_step=controller.regeneration=true,regeneration.method=kryczka2015_sole,regeneration.sagittal_deviation=step \
    --variant kryczka2015_sole_noblend=controller.regeneration=true,regeneration.method=kryczka2015_sole,regeneration.wait_for_blend=false \
    --variant off_kalman=controller.regeneration=false,estimator.method=kalman \
    --variant kryczka2015_sole_step_kalman=controller.regeneration=true,regeneration.method=kryczka2015_sole,regeneration.sagittal_deviation=step,estimator.method=kalman \
    --jobs "$JOBS" --out "$RUNS/directions"
