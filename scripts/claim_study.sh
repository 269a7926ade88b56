#!/usr/bin/env bash
# The study of what reaches the paper's mountain-range claim (no robot collisions in 500 test
# scenarios) at the paper's loss weights (alpha_col = 100, min_dist = 1.0), and the same
# variants on the waypoint, twelve-robot and corridor experiments:
#
#   scripts/claim_study.sh mountain     # results/mountain_claim_study/ (seeds 1-5 per factor)
#   scripts/claim_study.sh waypoints    # results/mountain_waypoints_study/ (seeds 1-3)
#   scripts/claim_study.sh swap12       # results/swap12_study/ (seeds 1-3)
#   scripts/claim_study.sh corridor     # results/corridor_study/ (seeds 1-3)
#   scripts/claim_study.sh summaries [mountain|waypoints|swap12|corridor]
#                                       # only the compare folders, splits and summary.md
#                                       # (of every study, or of the one named)
#
# Each factor is one `rpb sweep` of one config over the seeds (a re-run skips complete runs
# and resumes partial ones), run under `nice` with one run at a time on all cores. Then
# `rpb compare` of all the study's sweep folders on the config's own test scenarios
# (compare/per_seed.csv, aggregate.csv), one `rpb eval` per run with every test trajectory
# (kept in a temporary folder only) for the split of the collisions into crossing and other
# scenarios (crossing_split.csv), and summary.md from those CSVs
# (scripts/summarise_claim_study.py).
set -euo pipefail
cd "$(dirname "$0")/.."
rpb=${RPB:-target/release/rpb}
# The studies are written into results/, not into the user's runs/.
export RPB_RUNS=results
[[ -x $rpb ]] || cargo build --release --locked --quiet
threads=${THREADS:-2}
which=${1:-mountain}
# The evaluations of the crossing split (every test trajectory) live here only.
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

sweep() { # OUT CONFIG SEEDS
  nice -n 5 "$rpb" sweep "$2" --seeds "$3" --out "$1" --jobs 1 --threads "$threads" > /dev/null
}

# Whether every run of the sweep folder DIR has finished training (compare refuses others).
complete() { # DIR
  [[ -f $1/sweep.toml ]] || return 1
  local runs done
  runs=$(grep -c '^dir = ' "$1/sweep.toml")
  done=$(grep -l '^done: ' "$1"/*/train.log 2> /dev/null | wc -l)
  if [[ $done -ne $runs ]]; then
    echo "$1: $done of $runs runs trained, left out of the summary" >&2
    return 1
  fi
}

# The compare folder, the crossing split of every run and the summary of a study folder on
# CONFIG's test scenarios: DIR/compare$SUFFIX/, DIR/crossing_split$SUFFIX.csv,
# DIR/summary$SUFFIX.md.
summarise() { # DIR SUFFIX CONFIG MIN_DIST TITLE FOLDERS... (OUTSIDE: labels not at the paper's weights)
  local dir=$1 suffix=$2 config=$3 min_dist=$4 title=$5
  shift 5
  local split=$dir/crossing_split$suffix.csv
  "$rpb" compare "$@" --config "$config" --out "$dir/compare$suffix" --trajectories 0 \
    --force > /dev/null
  local horizon
  horizon=$(grep -m1 '^horizon' "$config" | sed 's/[^0-9]*\([0-9]*\).*/\1/')
  echo "controller,seed,crossing_scenarios,noncrossing_scenarios,collisions_crossing,collisions_noncrossing,rollouts_with_collision_crossing,rollouts_with_collision_noncrossing" \
    > "$split"
  for folder in "$@"; do
    for run in "$folder"/seed*; do
      [[ -f $run/best.json ]] || continue
      "$rpb" eval "$run" --config "$config" --horizon "$horizon" --trajectories 100000 \
        --precision 17 --out "$tmp/eval" --force > /dev/null
      local label
      label=$(sed -n 's/^name = "\(.*\)"/\1/p' "$run/config.toml" | head -1)
      echo "$label,${run##*seed},$(python3 scripts/summarise_claim_study.py split "$tmp/eval" "$min_dist")" \
        >> "$split"
    done
  done
  python3 scripts/summarise_claim_study.py summary "$dir/compare$suffix" "$split" \
    --title "$title" --outside "${OUTSIDE:-}" > "$dir/summary$suffix.md"
}

mountain_study() {
  local d=results/mountain_claim_study c=configs/mountain_claim_study
  mkdir -p $d
  if [[ $which != summaries ]]; then
    sweep $d/baseline configs/mountain.toml 1,2,3,4,5
    for f in $(mountain_factors); do sweep $d/$f $c/$f.toml 1,2,3,4,5; done
  fi
  local folders=($d/baseline)
  for f in $(mountain_factors); do complete $d/$f && folders+=($d/$f); done
  # The stronger collision weight with a training margin alone (configs/mountain_variants/
  # col1000_margin.toml) is the sweep of `scripts/reproduce.sh seeds`, not trained again.
  [[ -f results/seeds/mountain_col1000_margin/sweep.toml ]] &&
    folders+=(results/seeds/mountain_col1000_margin)
  OUTSIDE=mountain_claim_study_outside_weights_reference_aware_col1000_margin,mountain_col1000_margin \
    summarise $d "" configs/mountain.toml 1.0 \
    "The mountain-range claim at the paper's loss weights (alpha_col = 100, min_dist = 1.0), training seeds 1-5" \
    "${folders[@]}"
}

# The factors, in the order of the table (configs/mountain_claim_study/<factor>.toml): the
# reference-aware M1, M2's inputs, the training set/epochs/batch, M2's initialisation, the
# learning-rate schedule, the REN's size, then combinations; last, outside the paper's weights,
# the check of the explanation (a stronger collision weight with a training margin, with the
# reference-aware M1; without it, it is results/seeds/mountain_col1000_margin).
MOUNTAIN_FACTORS="reference_aware relative_positions reference_aware_relative_positions
  paper_code_defaults paper_code_defaults_reference_aware pytorch_init lr_decay ren12
  reference_aware_ren12_pytorch_init outside_weights_reference_aware_col1000_margin"
mountain_factors() {
  for f in $MOUNTAIN_FACTORS; do
    [[ -f configs/mountain_claim_study/$f.toml ]] && echo "$f"
  done
  return 0
}

variant_study() { # NAME CONFIG MIN_DIST TITLE [SUFFIX TEST_CONFIG TITLE]
  local name=$1 config=$2 min_dist=$3 title=$4
  local d=results/${name}_study c=configs/${name}_study
  mkdir -p $d
  if [[ $which != summaries ]]; then
    sweep $d/baseline "$config" 1,2,3
    for f in $c/*.toml; do sweep $d/$(basename "$f" .toml) "$f" 1,2,3; done
  fi
  local folders=($d/baseline)
  for f in $c/*.toml; do folders+=($d/$(basename "$f" .toml)); done
  summarise $d "" "$config" "$min_dist" "$title" "${folders[@]}"
  if [[ $# -ge 7 ]]; then summarise $d "$5" "$6" "$min_dist" "$7" "${folders[@]}"; fi
}

waypoints_study() {
  variant_study mountain_waypoints configs/mountain_waypoints.toml 1.0 \
    "Mountain range with waypoints: the study's variants, training seeds 1-3"
}
swap12_study() {
  variant_study swap12 configs/swap12.toml 0.5 \
    "Twelve-robot swap: the study's variants, training seeds 1-3"
}
corridor_study() {
  variant_study corridor configs/corridor.toml 1.0 \
    "Corridor (unseen straight target): the reference-aware M1, training seeds 1-3" \
    _random configs/corridor_random_targets.toml \
    "Corridor (500 random targets): the reference-aware M1, training seeds 1-3"
}
usage() { sed -n '2,22p' "$0"; exit 2; }

case $which in
  mountain | waypoints | swap12 | corridor) "${which}_study" ;;
  summaries)
    case ${2:-all} in
      mountain | waypoints | swap12 | corridor) "${2}_study" ;;
      all) mountain_study; waypoints_study; swap12_study; corridor_study ;;
      *) usage ;;
    esac ;;
  *) usage ;;
esac
