#!/usr/bin/env bash
# The push envelope that ships (docs/results.md "The push envelope"), measured with
# gaitregen sweep: both push scenarios, one 0.1 s push, toward the stance foot at phases 0.1-0.7
# and swing-side, forward and backward at phases 0.3 and 0.6, forces 40-150 N (the other
# directions 40-300 N) in 5 N steps, for
# every step-adjustment method and regeneration off; dcm_timing also under the paper's trigger
# (regeneration.resolve = "trigger") beside its own every-period re-solve; kryczka2015_sole also
# with sagittal stepping and with a new plan allowed while the last blends in. Results in
# $RUNS/envelope-*/ (envelope.md,
# envelope.png, results.parquet; RUNS=results for the shipped ones); a killed sweep resumes with
# the same command; ONLY="dcm_timing ihmc_icp" runs those variants alone (into the same results,
# resumed: drop their old rows first, benchmarks/drop_variants.py). 8,622 cells: ~50 min on 2 cores. benchmarks/results_pages.py makes the
# README tables from results/.
set -euo pipefail
cd "$(dirname "$0")/.."
G=${GAITREGEN:-.venv/bin/gaitregen}
RUNS=${RUNS:-runs}   # RUNS=results: the sweeps that ship (benchmarks/results_pages.py)
JOBS=${JOBS:-2}
VARIANTS=(
  --variant off=controller.regeneration=false
  --variant position_only=controller.regeneration=true,regeneration.method=position_only
  --variant kryczka2015=controller.regeneration=true,regeneration.method=kryczka2015
  --variant dcm_timing=controller.regeneration=true,regeneration.method=dcm_timing
  --variant dcm_timing_trigger=controller.regeneration=true,regeneration.method=dcm_timing,regeneration.resolve=trigger
  --variant ihmc_icp=controller.regeneration=true,regeneration.method=ihmc_icp
  --variant kryczka2015_sole=controller.regeneration=true,regeneration.method=kryczka2015_sole
  --variant kryczka2015_sole_step=controller.regeneration=true,regeneration.method=kryczka2015_sole,regeneration.sagittal_deviation=step
  --variant kryczka2015_sole_noblend=controller.regeneration=true,regeneration.method=kryczka2015_sole,regeneration.wait_for_blend=false
)
if [ -n "${ONLY:-}" ]; then   # ONLY="name ...": these variants only, added to the results there
  picked=()                  # (after a change to those methods: drop their rows first)
  for ((i = 0; i < ${#VARIANTS[@]}; i += 2)); do
    for name in $ONLY; do
      if [[ "${VARIANTS[i+1]}" == "$name="* ]]; then picked+=("${VARIANTS[i]}" "${VARIANTS[i+1]}"); fi
    done
  done
  VARIANTS=("${picked[@]}")
fi
STEPPING=(experiments/push_stepping.toml --set duration=11
          --set 'push=[{step=4, phase=0.1, force=80.0, duration=0.1, direction="stance"}]')
WALKING=(experiments/push_walking.toml --set duration=13)
FORCES=push.0.force=40:150:5
FORCES_OTHER=push.0.force=40:300:5   # the other directions: forward pelvis pushes of 150 N
#                                       fell for no method; 300 N is a 0.88 m/s COM velocity change
for what in stepping walking; do
  if [ "$what" = stepping ]; then S=("${STEPPING[@]}"); else S=("${WALKING[@]}"); fi
  "$G" sweep "${S[@]}" --jobs "$JOBS" --out "$RUNS/envelope-$what-stance" \
      --grid push.0.phase=0.1:0.7:0.1 --grid "$FORCES" "${VARIANTS[@]}"
  "$G" sweep "${S[@]}" --jobs "$JOBS" --out "$RUNS/envelope-$what-other" \
      --grid push.0.direction=swing,forward,backward --grid push.0.phase=0.3,0.6 \
      --grid "$FORCES_OTHER" "${VARIANTS[@]}"
done
