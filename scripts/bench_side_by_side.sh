#!/usr/bin/env bash
# Before/after throughput of rpb builds measured side by side: `rpb bench --threads 1` of
# each build in turn, ROUNDS times (builds alternate, so a change of the machine's speed
# during the sitting hits every build alike), written as one long-format CSV (every epoch
# case of the one-thread bench) and summarised per build and case: the median throughput
# and the median over rounds of its ratio to the first build's first epoch case.
#
#   scripts/bench_side_by_side.sh OUT.csv ROUNDS NAME=BINARY [NAME=BINARY ...] [-- CONFIG]
#
# e.g. (a build of an older commit in a worktree, then this one):
#   git worktree add /tmp/old 768d340 && (cd /tmp/old && cargo build --release)
#   scripts/bench_side_by_side.sh /tmp/side.csv 9 old=/tmp/old/target/release/rpb \
#       new=target/release/rpb
set -euo pipefail
[ $# -ge 3 ] || { sed -n 2,14p "$0" >&2; exit 2; }
out=$1 rounds=$2
shift 2
builds=()
config=()
while [ $# -gt 0 ]; do
    if [ "$1" = "--" ]; then shift; config=("$@"); break; fi
    case $1 in
        *=*) builds+=("$1") ;;
        *) echo "expected NAME=BINARY, got '$1'" >&2; exit 2 ;;
    esac
    shift
done
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
echo "round,build,case,threads,median_s,rollouts_per_s" > "$out.partial"
for r in $(seq 1 "$rounds"); do
    for b in "${builds[@]}"; do
        name=${b%%=*} bin=${b#*=}
        "$bin" bench "${config[@]}" --threads 1 --out "$tmp" > /dev/null
        python3 - "$tmp/bench.csv" "$r" "$name" >> "$out.partial" <<'EOF'
import csv, sys
path, rnd, name = sys.argv[1:]
for row in csv.DictReader(open(path)):
    if row["case"].startswith("epoch"):
        print(f'{rnd},{name},"{row["case"]}",{row["threads"]},{row["median_s"]},{row["rollouts_per_s"]}')
EOF
        echo "round $r/$rounds: $name" >&2
    done
done
mv "$out.partial" "$out"
python3 - "$out" <<'EOF'
import csv, statistics as st, sys
rows = list(csv.DictReader(open(sys.argv[1])))
builds = list(dict.fromkeys(r["build"] for r in rows))
cases = list(dict.fromkeys(r["case"] for r in rows))
# per[build][case][round]: the round's best one-thread throughput of that case.
per = {b: {} for b in builds}
for r in rows:
    d = per[r["build"]].setdefault(r["case"], {})
    d[r["round"]] = max(d.get(r["round"], 0.0), float(r["rollouts_per_s"]))
base = builds[0]
base_case = next(iter(per[base]))
print(f"one-thread epoch throughput, {len(per[base][base_case])} alternating rounds"
      f" (rollouts/s); ratios against {base}'s '{base_case}' in the same round")
for b in builds:
    for c in cases:
        if c not in per[b]:
            continue
        xs = list(per[b][c].values())
        line = f"  {b:>8} {c}: median {st.median(xs):.0f} [min {min(xs):.0f} – max {max(xs):.0f}]"
        if (b, c) != (base, base_case):
            ratios = [v / per[base][base_case][k] for k, v in per[b][c].items()
                      if k in per[base][base_case]]
            q = st.quantiles(ratios, n=4) if len(ratios) > 1 else [ratios[0]] * 3
            line += (f"\n           {st.median(ratios):.2f}× (median over rounds; quartiles"
                     f" {q[0]:.2f}–{q[2]:.2f}, range {min(ratios):.2f}–{max(ratios):.2f})")
        print(line)
EOF
