#!/usr/bin/env bash
# The figures of the paper's three experiments on the default robot (README.md, docs/figures/):
# each scenario with its controller switch off (black) and on (red), seed 0, plotted with
# gaitregen plot. Runs in runs/figures-*/ (kept); about 30 s.
set -euo pipefail
cd "$(dirname "$0")/.."
G=${GAITREGEN:-.venv/bin/gaitregen}
for pair in com_feedback:controller.feedback push_stepping:controller.regeneration \
            push_walking:controller.regeneration; do
  name=${pair%%:*}; switch=${pair#*:}
  rm -rf "runs/figures-$name-off" "runs/figures-$name-on"
  "$G" run "experiments/$name.toml" --set "$switch=false" --out "runs/figures-$name-off" > /dev/null
  "$G" run "experiments/$name.toml" --set "$switch=true" --out "runs/figures-$name-on" > /dev/null
  "$G" plot "runs/figures-$name-off" "runs/figures-$name-on" --out "docs/figures/$name"
done
