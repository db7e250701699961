#!/usr/bin/env bash
# The knife-edge bands of the two shipped push experiments with kryczka2015_sole
# (docs/methods/kryczka2015_sole.md): push_stepping's four
# pushes and push_walking's one, all at the same force F, in 2 N steps from FROM to TO; one line
# per run: F, outcome, the pushed steps' durations and the steps after them [s] (measured from
# contact forces, summary.json; "nan": the step was not taken), and the steps the pushes came in
# (a push whose step is not reached in the scenario's duration is not applied). The scenario
# files are not changed (--set only).
#   benchmarks/sole_bands.sh [METHOD] [FROM] [TO]     (default kryczka2015_sole 76 130)
set -euo pipefail
cd "$(dirname "$0")/.."
G=${GAITREGEN:-.venv/bin/gaitregen}
PY=${PYTHON:-.venv/bin/python}
METHOD=${1:-kryczka2015_sole}
FROM=${2:-76}
TO=${3:-130}
OUT=$(mktemp -d)
trap 'rm -rf "$OUT"' EXIT
for what in ${WHAT:-stepping walking}; do
  for ((F = FROM; F <= TO; F += 2)); do
    if [ "$what" = stepping ]; then
      SETS=(--set push.0.force=$F --set push.1.force=$F --set push.2.force=$F --set push.3.force=$F)
      PUSHED="4 8 12 16"
    else
      SETS=(--set push.0.force=$F)
      PUSHED="6"
    fi
    "$G" run "experiments/push_$what.toml" --set regeneration.method="$METHOD" "${SETS[@]}" \
        --out "$OUT/$what-$F" > /dev/null 2>&1
    "$PY" - "$OUT/$what-$F/summary.json" "$what" "$F" "$PUSHED" <<'PYEOF'
import json, sys
s = json.load(open(sys.argv[1]))
steps = {st["index"]: st["duration"] for st in s["steps"]}
parts = []
for k in map(int, sys.argv[4].split()):
    parts.append(f"step {k} {steps.get(k, float('nan')):.2f} s, next {steps.get(k + 1, float('nan')):.2f}, "
                 f"{steps.get(k + 2, float('nan')):.2f} s")
outcome = f"FELL at {s['fall_time']:.2f} s" if s["fell"] else "survived"
pushed = sorted(p["step"] for p in s["pushes"])
print(f"{sys.argv[2]} {sys.argv[3]} N: {outcome}; pushes applied in steps {pushed}; "
      + "; ".join(parts))
PYEOF
  done
done
