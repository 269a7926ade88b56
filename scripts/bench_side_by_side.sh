#!/usr/bin/env bash
# Before/after throughput of rpb builds measured side by side: `rpb bench --threads 1` of
# each build in turn, ROUNDS times (builds alternate, so a change of the machine's speed
# during the sitting hits every build alike), written as one long-format CSV and summarised
# as the median epoch throughput per build and the median over rounds of each build's ratio
# to the first one.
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
per = {b: {} for b in builds}
for r in rows:
    per[r["build"]].setdefault(r["round"], []).append(float(r["rollouts_per_s"]))
base = builds[0]
print(f"one-thread epoch throughput, {len(per[base])} alternating rounds (rollouts/s)")
for b in builds:
    xs = [x for v in per[b].values() for x in v]
    line = f"  {b:>8}: median {st.median(xs):8.0f}  [min {min(xs):.0f} – max {max(xs):.0f}]"
    if b != base:
        ratios = [max(per[b][k]) / max(per[base][k]) for k in per[b]]
        line += (f"  {st.median(ratios):.2f}× {base} (median over rounds of the round's"
                 f" best; range {min(ratios):.2f}–{max(ratios):.2f})")
    print(line)
EOF
