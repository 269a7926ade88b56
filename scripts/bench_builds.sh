#!/usr/bin/env bash
# Every case of `rpb bench` (all thread counts) for two or more rpb builds, the builds taking
# turns ROUNDS times (a change of the machine's speed during the sitting hits every build
# alike), written as one long-format CSV — a row per round, build, case and thread count —
# and summarised per case: each build's median time and the median over rounds of the
# round's speed-up over the first build (its time divided by the build's).
# scripts/bench_side_by_side.sh is the one-thread epoch throughput alone.
#
#   scripts/bench_builds.sh OUT.csv ROUNDS NAME=BINARY [NAME=BINARY ...]
#
# e.g. (a build of an older commit in a worktree, then this one):
#   git worktree add /tmp/old 4c02c92 && (cd /tmp/old && cargo build --release)
#   scripts/bench_builds.sh /tmp/builds.csv 6 old=/tmp/old/target/release/rpb \
#       new=target/release/rpb
set -euo pipefail
[ $# -ge 4 ] || { sed -n 2,14p "$0" >&2; exit 2; }
out=$1 rounds=$2
case $rounds in
    '' | *[!0-9]* | 0) echo "ROUNDS must be a positive whole number, not '$rounds'" >&2; exit 2 ;;
esac
shift 2
names=()
for b in "$@"; do
    case $b in
        *=*) ;;
        *) echo "expected NAME=BINARY, got '$b'" >&2; exit 2 ;;
    esac
    name=${b%%=*}
    for n in "${names[@]}"; do
        [ "$n" != "$name" ] || { echo "two builds are called '$name'" >&2; exit 2; }
    done
    names+=("$name")
done
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
echo "round,build,commit,case,threads,median_s" > "$out.partial"
for r in $(seq 1 "$rounds"); do
    for b in "$@"; do
        name=${b%%=*} bin=${b#*=}
        "$bin" bench --out "$tmp" > /dev/null
        commit=$("$bin" --version | awk '{print $NF}' | tr -d '()')
        python3 - "$tmp/bench.csv" "$r" "$name" "$commit" >> "$out.partial" <<'EOF'
import csv, sys
path, rnd, name, commit = sys.argv[1:]
w = csv.writer(sys.stdout, lineterminator="\n")
for row in csv.DictReader(open(path)):
    w.writerow([rnd, name, commit, row["case"], row["threads"], row["median_s"]])
EOF
        echo "round $r/$rounds: $name" >&2
    done
done
mv "$out.partial" "$out"
python3 - "$out" <<'EOF'
import csv, statistics as st, sys
rows = list(csv.DictReader(open(sys.argv[1])))
builds = list(dict.fromkeys(r["build"] for r in rows))
keys = list(dict.fromkeys((r["case"], r["threads"]) for r in rows))
t = {}
for r in rows:
    t[(r["build"], r["case"], r["threads"], r["round"])] = float(r["median_s"])
rounds = sorted({r["round"] for r in rows}, key=int)
base = builds[0]
print(f"every rpb bench case, {len(rounds)} alternating rounds: median time per build;"
      f" speed-up over {base} (median over rounds of the round's ratio, quartiles)")
for case, th in keys:
    line = f"  {case} [{th} thread{'s' if th != '1' else ''}]:"
    for b in builds:
        xs = [t[k] for k in ((b, case, th, r) for r in rounds) if k in t]
        if xs:
            line += f" {b} {st.median(xs) * 1e3:.4g} ms"
    for b in builds[1:]:
        ratios = [t[(base, case, th, r)] / t[(b, case, th, r)] for r in rounds
                  if (base, case, th, r) in t and (b, case, th, r) in t]
        if ratios:
            q = st.quantiles(ratios, n=4) if len(ratios) > 1 else [ratios[0]] * 3
            line += f"; {b} {st.median(ratios):.2f}× ({q[0]:.2f}–{q[2]:.2f})"
    print(line)
EOF
