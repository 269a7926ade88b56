#!/usr/bin/env bash
# Bit-identity of training results across a change: trains every committed config
# (configs/*.toml but example.toml, and configs/mountain_variants/*.toml) with the rpb of this
# checkout and with the rpb of a reference revision, and compares the results field by field.
#
#   scripts/check_identity.sh REV            # build REV in a temporary worktree, then compare
#   scripts/check_identity.sh --baseline DIR # compare with runs trained before into DIR/<name>/
#   scripts/check_identity.sh --save DIR     # train with this checkout only, into DIR/<name>/
#
# Options (before the mode): --threads N (default 2), --only NAME[,NAME...] (config names as
# below, e.g. corridor,mountain_variants_batch5).
#
# What must be equal: every field of checkpoint.json and best.json except those that record
# how or when the run was made (wall_seconds, rpb_version and provenance), and every column of
# loss_curve.csv except wall_seconds. Floats are compared as the exact JSON/CSV text rpb wrote
# (shortest round-trip form), so equal text means equal bits. Exits 1 on the first difference
# it reports per config, after checking all of them.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD

threads=2
only=""
while [ $# -gt 0 ]; do
  case "$1" in
    --threads) threads=$2; shift 2 ;;
    --only) only=$2; shift 2 ;;
    *) break ;;
  esac
done
[ $# -ge 1 ] || { sed -n '2,17p' "$0"; exit 2; }

configs() {
  for c in configs/*.toml configs/mountain_variants/*.toml; do
    n=$(echo "$c" | sed 's#^configs/##; s#/#_#g; s#\.toml$##')
    [ "$n" = example ] && continue
    if [ -n "$only" ] && ! echo ",$only," | grep -q ",$n,"; then continue; fi
    echo "$n $c"
  done
}

cargo build --release --locked --quiet
new_bin="${CARGO_TARGET_DIR:-$root/target}/release/rpb"

train_all() { # BIN DIR
  local bin=$1 dir=$2
  mkdir -p "$dir"
  configs | while read -r n c; do
    if [ -f "$dir/$n/best.json" ] && [ -f "$dir/$n/.rpb-output" ]; then continue; fi
    "$bin" train "$c" --out "$dir/$n" --quiet --threads "$threads" --force
  done
}

mode=$1
case "$mode" in
  --save)
    train_all "$new_bin" "$2"
    echo "trained $(configs | wc -l) configs into $2"
    exit 0 ;;
  --baseline)
    base_dir=$2 ;;
  *)
    rev=$(git rev-parse --verify "$mode^{commit}")
    wt=$(mktemp -d)
    trap 'git worktree remove --force "$wt" >/dev/null 2>&1 || true' EXIT
    git worktree add --detach --quiet "$wt" "$rev"
    (cd "$wt" && CARGO_TARGET_DIR="$wt/target" cargo build --release --locked --quiet)
    base_dir="$root/target/identity/$(git rev-parse --short "$rev")"
    train_all "$wt/target/release/rpb" "$base_dir" ;;
esac

new_dir="$root/target/identity/new"
rm -rf "$new_dir"
train_all "$new_bin" "$new_dir"

status=0
while read -r n c; do
  if python3 - "$base_dir/$n" "$new_dir/$n" <<'EOF'
import csv, json, sys
base, new = sys.argv[1], sys.argv[2]
SKIP = {"wall_seconds", "rpb_version", "provenance"}
def fields(path):
    with open(path) as f:
        d = json.load(f, parse_float=str, parse_int=str)
    return {k: v for k, v in d.items() if k not in SKIP}
def curve(path):
    with open(path) as f:
        rows = list(csv.DictReader(f))
    return [{k: v for k, v in r.items() if k != "wall_seconds"} for r in rows]
bad = []
for name in ("checkpoint.json", "best.json"):
    a, b = fields(f"{base}/{name}"), fields(f"{new}/{name}")
    for k in sorted(set(a) | set(b)):
        if a.get(k) != b.get(k):
            bad.append(f"{name}: field {k} differs")
if curve(f"{base}/loss_curve.csv") != curve(f"{new}/loss_curve.csv"):
    bad.append("loss_curve.csv differs")
if bad:
    print("  " + "\n  ".join(bad))
    sys.exit(1)
EOF
  then echo "identical  $n"
  else echo "DIFFERENT  $n"; status=1
  fi
done < <(configs)
exit $status
