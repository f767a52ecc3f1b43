#!/usr/bin/env bash
# Train and evaluate the methods of docs/results.md to one budget, with the project's own
# commands (run from the repository root, in the virtual environment):
#
#   docs/scripts/methods.sh train METHOD [BUDGET]     # configs/train/METHOD.yaml -> runs/METHOD,
#                                                     # then models/METHOD/ (weights, config, curves)
#   docs/scripts/methods.sh eval METHOD [CHECKPOINT]  # the three courses -> results/eval/METHOD/
#   racon report                                      # docs/results.md from results/
#
# BUDGET is seconds of training time (7080), or iterations with an "it" suffix (725it: equal
# samples for every method, whatever the machine's speed that day); default: the config's
# max_wall_s. A stopped run resumes where it was when `train` is run again. Run one at a
# time: the machine has 2 cores.
set -euo pipefail

usage() { sed -n '2,13p' "$0" >&2; exit 2; }
[ $# -ge 2 ] || usage
what=$1
method=$2
config=configs/train/$method.yaml
[ -f "$config" ] || { echo "no config $config" >&2; exit 2; }

case $what in
  train)
    run=runs/$method
    args=(train "$config" --run-dir "$run")
    [ -f "$run/last.safetensors" ] && args+=(--resume)
    if [ $# -ge 3 ]; then
      case $3 in
        *it) args+=(--set "iterations=${3%it}" --set "max_wall_s=86400") ;;
        *) args+=(--set "max_wall_s=$3") ;;
      esac
    fi
    racon "${args[@]}"
    mkdir -p "models/$method"
    cp "$run/last.safetensors" "$run/config.json" "$run/metrics.csv" "models/$method/"
    echo "models/$method/ holds the trained weights, their config and the training curves"
    ;;
  eval)
    ckpt=${3:-models/$method/last.safetensors}
    out=results/eval/$method
    mkdir -p "$out"
    racon eval "$ckpt" --out "$out/speed_steps.json" > /dev/null
    racon eval "$ckpt" --course database_switch --out "$out/database_switch.json" > /dev/null
    racon eval "$ckpt" --course database_switch --database locomotion --database zombie \
      --plug-in zombie --out "$out/plugin_zombie.json" > /dev/null
    echo "wrote $out/{speed_steps,database_switch,plugin_zombie}.json"
    ;;
  *) usage ;;
esac
