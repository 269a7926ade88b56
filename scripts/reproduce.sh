#!/usr/bin/env bash
# Reproduces the paper's two experiments end to end with the full settings: train, evaluate,
# compare (base controller vs bPB vs rPB on identical scenarios) and plot. Writes into
# results/ (replacing earlier runs of the same experiments only once each new one is
# complete) and records the run times and the machine in results/machine.md.
#
#   scripts/reproduce.sh            # both experiments and the mismatch study (about 20 minutes
#                                   # on 2 cores)
#   scripts/reproduce.sh corridor   # only the corridor (bPB vs rPB)
#   scripts/reproduce.sh mountain   # only the mountain range
#   scripts/reproduce.sh mountain-variants   # the investigation of the mountain claim
#                                   # (configs/mountain_variants/, about 25 minutes)
#   scripts/reproduce.sh mismatch   # Theorem 2: the paper's controller, one trained on a family
#                                   # of perturbed plants and two γ-REN ones (one with a certified
#                                   # small gain) on perturbed plants, with `rpb certify`
#   scripts/reproduce.sh kinds      # the linear and pendulum plants: base vs bPB vs rPB, three
#                                   # training seeds each on one test set (about 3 minutes)
#   scripts/reproduce.sh seeds      # the paper's claims over training seeds 1–5: corridor bPB
#                                   # and rPB, the mountain range with the code's and with the
#                                   # stronger collision settings, on fixed test sets
#                                   # (results/seeds/; about 25 minutes on 2 cores)
#   scripts/reproduce.sh figures    # only the evaluations, comparisons and figures of the
#                                   # committed runs (no training; a few minutes)
set -euo pipefail
cd "$(dirname "$0")/.."
which="${1:-all}"
cargo build --release --locked
rpb=./target/release/rpb
mkdir -p results
# The paper's results are written into results/ (rpb's folder of shipped results), not into
# the user's runs/: runs are named and trained there.
export RPB_RUNS=results
k=8   # scenarios per trajectory file (the ones the figures overlay)
k2=5  # the same for the linear and pendulum plants (their extended horizon is 1200 steps)

# Trains CONFIG unless its run folder already holds the complete run of the same config
# (`--resume` then has nothing left to do; it refuses a different config).
train_once() {
  $rpb train "$1" --resume --quiet 2> /dev/null || $rpb train "$1" --force --quiet
}

if [[ $which == all || $which == corridor ]]; then
  $rpb train configs/corridor_bpb.toml --force --quiet
  $rpb train configs/corridor.toml --force --quiet
  for run in corridor_bpb corridor; do
    $rpb eval $run --trajectories $k --precision 17 --force
  done
  # The unseen straight target (the paper's Fig. 3), then 500 random targets from P.
  $rpb compare corridor_bpb corridor --config configs/corridor.toml \
    --out results/corridor_compare_straight --trajectories $k --precision 17 --force
  $rpb compare corridor_bpb corridor --config configs/corridor_random_targets.toml \
    --out results/corridor_compare_random --trajectories $k --precision 17 --force
  for d in corridor corridor_bpb corridor_compare_straight corridor_compare_random; do
    $rpb plot results/$d > /dev/null
  done
fi

if [[ $which == all || $which == mountain ]]; then
  $rpb train configs/mountain.toml --force --quiet
  $rpb eval mountain --trajectories $k --precision 17 --force
  $rpb compare mountain --config configs/mountain.toml --out results/mountain_compare --trajectories $k --precision 17 --force
  # The two scenarios the paper illustrates (Fig. 4): diagonal and straight targets.
  for v in diagonal straight; do
    $rpb compare mountain --config configs/mountain_$v.toml --out results/mountain_compare_$v --trajectories $k --precision 17 --force
  done
  for d in mountain mountain_compare mountain_compare_diagonal mountain_compare_straight; do
    $rpb plot results/$d > /dev/null
  done
fi

if [[ $which == all || $which == kinds ]]; then
  for kind in linear pendulum; do
    seeds=results/${kind}_seeds
    rm -rf "$seeds" && mkdir -p "$seeds"
    for run in $kind ${kind}_bpb; do
      # Seed 1 is the config's own: the main run, evaluated and plotted.
      $rpb train configs/$run.toml --force --quiet
      $rpb eval $run --trajectories $k2 --precision 17 --force
      for s in 2 3; do
        $rpb train configs/$run.toml --seed $s --out "$seeds/${run}_s$s" --force --quiet
      done
    done
    # Every run on the test set of configs/$kind.toml (its seed is fixed, whatever the
    # training seed was).
    $rpb compare ${kind}_bpb $kind --config configs/$kind.toml --out results/${kind}_compare --trajectories $k2 --precision 17 --force
    $rpb compare results/$kind "$seeds/${kind}_s2" "$seeds/${kind}_s3" \
      results/${kind}_bpb "$seeds/${kind}_bpb_s2" "$seeds/${kind}_bpb_s3" \
      --config configs/$kind.toml --out "$seeds/compare" --trajectories 0 > /dev/null
    python3 scripts/summarise_seeds.py "$seeds/compare/compare.csv" > "$seeds/summary.md"
    # The set-point where the base controller overshoots most, for the figures.
    near=$([[ $kind == linear ]] && echo near_wall || echo near_limit)
    $rpb compare ${kind}_bpb $kind --config configs/${kind}_$near.toml --out results/${kind}_compare_$near --trajectories $k2 --precision 17 --force
    for d in $kind ${kind}_bpb ${kind}_compare ${kind}_compare_$near; do
      $rpb plot results/$d > /dev/null
    done
  done
  # The trained controllers on true plants that differ from their model, over 4000 steps
  # (their M has no certified gain: Theorem 2 promises nothing; this shows what happens).
  train_once configs/pendulum_family.toml
  for kind in linear pendulum; do
    out=results/${kind}_mismatch
    rm -rf "$out.staging" && mkdir -p "$out.staging"
    if [[ $kind == linear ]]; then
      runs=(linear_bpb linear)
      conds=(nominal "B[0][0]=-10%,B[2][0]=-10%" "B[0][0]=+10%,B[2][0]=+10%" "B[0][0]=-20%,B[2][0]=-20%")
    else
      runs=(pendulum_bpb pendulum pendulum_family)
      conds=(nominal mass=-10% mass=+10% mass=+20%)
    fi
    for i in "${!conds[@]}"; do
      cond=${conds[$i]}
      flag=(); [[ $cond == nominal ]] || flag=(--mismatch "$cond")
      $rpb compare "${runs[@]}" --config configs/$kind.toml "${flag[@]}" --horizon 4000 \
        --out "$out.staging/$i" --trajectories 0 > /dev/null
      echo "$cond" > "$out.staging/$i/condition.txt"
    done
    python3 scripts/summarise_kinds_mismatch.py "$out.staging" > "$out.staging/summary.md"
    rm -rf "$out" && mv "$out.staging" "$out"
    cat "$out/summary.md"
  done
fi

if [[ $which == all || $which == mismatch ]]; then
  for cfg in mountain mountain_lipschitz mountain_certified mountain_family; do
    train_once configs/$cfg.toml
  done
  out=results/mountain_mismatch
  rm -rf "$out.staging" && mkdir -p "$out.staging"
  for cond in nominal mass=-30% mass=-10% mass=+10% mass=+30% b2=-30% b2=-10% b2=+10% b2=+30%; do
    name=${cond//[=%+]/}; name=${name/-/minus}
    flag=(); [[ $cond == nominal ]] || flag=(--mismatch "$cond")
    $rpb compare mountain mountain_family mountain_lipschitz mountain_certified --config configs/mountain.toml "${flag[@]}" \
      --horizon 4000 --out "$out.staging/$name" --trajectories 0 > /dev/null
    for run in mountain mountain_family mountain_lipschitz mountain_certified; do
      if [[ $cond == nominal ]]; then
        $rpb certify results/$run --out "$out.staging/$name/certificate_$run.json" > /dev/null
      else
        $rpb certify results/$run --mismatch "$cond" --out "$out.staging/$name/certificate_$run.json" > /dev/null
      fi
    done
  done
  python3 scripts/summarise_mismatch.py "$out.staging" > "$out.staging/summary.md"
  rm -rf "$out" && mv "$out.staging" "$out"
  cat "$out/summary.md"
fi

if [[ $which == mountain-variants ]]; then
  mkdir -p results/mountain_variants
  for cfg in configs/mountain_variants/*.toml; do
    v=$(basename "$cfg" .toml)
    $rpb train "$cfg" --out "results/mountain_variants/$v" --force --quiet
    # The same 500 test scenarios as the main run.
    $rpb compare "results/mountain_variants/$v" --config configs/mountain.toml \
      --out "results/mountain_variants/compare_$v" --trajectories 0 > /dev/null
  done
  python3 scripts/summarise_variants.py results/mountain_variants > results/mountain_variants/summary.md
  # The variant that reaches the claim, on the paper's crossing scenario, next to the original.
  $rpb compare mountain results/mountain_variants/col1000_margin --config configs/mountain_diagonal.toml \
    --out results/mountain_variants/diagonal_col1000_margin --trajectories $k --precision 17 --force > /dev/null
  $rpb plot results/mountain_variants/diagonal_col1000_margin > /dev/null
  cat results/mountain_variants/summary.md
fi

if [[ $which == seeds ]]; then
  out=results/seeds
  mkdir -p $out
  # A re-run skips complete runs and resumes partial ones.
  for cfg in corridor corridor_bpb mountain mountain_variants/col1000_margin; do
    name=$(basename $cfg); [[ $name == col1000_margin ]] && name=mountain_col1000_margin
    $rpb sweep configs/$cfg.toml --seeds 1,2,3,4,5 --out $out/$name
  done
  for c in corridor_random_targets corridor; do
    $rpb compare $out/corridor_bpb $out/corridor --config configs/$c.toml \
      --out $out/compare_$c --trajectories 0 --force > /dev/null
  done
  $rpb compare $out/mountain $out/mountain_col1000_margin --config configs/mountain.toml \
    --out $out/compare_mountain --trajectories 0 --force
  # Theorem 2's premise: the paper's controller under a ±30 % mass mismatch, over 4000 steps.
  for m in -30 +30; do
    $rpb compare $out/mountain --config configs/mountain.toml --mismatch "mass=$m%" --horizon 4000 \
      --out "$out/mismatch_mass$m" --trajectories 0 --force > /dev/null
  done
  echo "done; see results/seeds/compare_*/compare.md"; exit 0
fi

if [[ $which == figures ]]; then
  for run in corridor_bpb corridor mountain linear linear_bpb pendulum pendulum_bpb; do
    n=$([[ $run == corridor* || $run == mountain ]] && echo $k || echo $k2)
    $rpb eval $run --trajectories $n --precision 17 --force > /dev/null
    $rpb plot results/$run > /dev/null
  done
  $rpb compare corridor_bpb corridor --config configs/corridor.toml \
    --out results/corridor_compare_straight --trajectories $k --precision 17 --force > /dev/null
  $rpb compare corridor_bpb corridor --config configs/corridor_random_targets.toml \
    --out results/corridor_compare_random --trajectories $k --precision 17 --force > /dev/null
  $rpb compare mountain --config configs/mountain.toml --out results/mountain_compare --trajectories $k --precision 17 --force > /dev/null
  for v in diagonal straight; do
    $rpb compare mountain --config configs/mountain_$v.toml --out results/mountain_compare_$v --trajectories $k --precision 17 --force > /dev/null
  done
  for kind in linear pendulum; do
    near=$([[ $kind == linear ]] && echo near_wall || echo near_limit)
    $rpb compare ${kind}_bpb $kind --config configs/$kind.toml --out results/${kind}_compare --trajectories $k2 --precision 17 --force > /dev/null
    $rpb compare ${kind}_bpb $kind --config configs/${kind}_$near.toml --out results/${kind}_compare_$near --trajectories $k2 --precision 17 --force > /dev/null
  done
  $rpb compare mountain results/mountain_variants/col1000_margin --config configs/mountain_diagonal.toml \
    --out results/mountain_variants/diagonal_col1000_margin --trajectories $k --precision 17 --force > /dev/null
  for d in corridor_compare_straight corridor_compare_random mountain_compare mountain_compare_diagonal \
    mountain_compare_straight linear_compare linear_compare_near_wall pendulum_compare \
    pendulum_compare_near_limit mountain_variants/diagonal_col1000_margin; do
    $rpb plot results/$d > /dev/null
  done
  echo "done; see results/README.md"
  exit 0
fi

# The kinds' runs alone do not rewrite the record of the paper's runs (their times are in
# results/README.md, section 4).
[[ $which == kinds ]] && { echo "done; see results/README.md"; exit 0; }
{
  echo "# Machine and run times"
  echo
  echo "- date: $(date -u +%Y-%m-%dT%H:%MZ)"
  echo "- rpb: $($rpb --version)"
  echo "- rustc: $(rustc --version)"
  echo "- cpu: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), $(nproc) cores"
  echo "- memory: $(free -g | awk '/Mem:/ {print $2}') GiB"
  echo
  echo "Training runs (wall-clock, all threads; from each run's train.log):"
  echo
  for log in results/*/train.log results/mountain_variants/*/train.log; do
    [[ -f $log ]] || continue
    echo "- ${log%/train.log}: $(grep '^done:' "$log" | tail -1)"
  done
} > results/machine.md
echo "done; see results/README.md and results/machine.md"
