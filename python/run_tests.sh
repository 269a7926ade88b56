#!/usr/bin/env bash
# Builds the Python package into a fresh virtual environment and runs its tests (pytest).
#
#   python/run_tests.sh [pytest arguments]
#
# Needs Rust (cargo), a C linker and Python >= 3.9 with venv; installs maturin, pytest,
# numpy and matplotlib from the package index into python/.venv-test (ignored by git,
# recreated on every run) and the package with `pip install ./python`. The tests compare
# rpb.train / rpb.evaluate / Controller.rollout with the `rpb` command line: the binary is
# taken from $RPB_BIN when set, else built here with `cargo build --release`. Anything
# missing is a failure (non-zero exit), never a skip.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/.." && pwd)"
python="${PYTHON:-python3}"
venv="$here/.venv-test"

command -v "$python" >/dev/null || { echo "run_tests.sh: $python not found (Python >= 3.9 is needed)" >&2; exit 1; }
command -v cargo >/dev/null || { echo "run_tests.sh: cargo not found (Rust is needed)" >&2; exit 1; }
"$python" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 9) else 1)' \
  || { echo "run_tests.sh: $python is older than 3.9" >&2; exit 1; }

if [[ -z "${RPB_BIN:-}" ]]; then
  (cd "$root" && cargo build --release --locked --quiet)
  RPB_BIN="$root/target/release/rpb"
fi
[[ -x "$RPB_BIN" ]] || { echo "run_tests.sh: no rpb binary at $RPB_BIN" >&2; exit 1; }
export RPB_BIN

rm -rf "$venv"
"$python" -m venv "$venv"
"$venv/bin/python" -m pip install --quiet --upgrade pip
"$venv/bin/python" -m pip install --quiet "maturin>=1.7,<2" pytest numpy matplotlib
# The package itself, built by maturin from this folder into the workspace's target/ (a
# second run reuses it), in the profile python-test (Cargo.toml: release, in parallel
# codegen units; a user's `pip install ./python` builds in release).
MATURIN_PEP517_ARGS="--profile python-test" "$venv/bin/python" -m pip install --quiet "$here"

cd "$here/tests"
exec "$venv/bin/pytest" -q -p no:cacheprovider "$@" .
