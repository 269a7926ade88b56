#!/usr/bin/env bash
# Builds the Python package into a fresh virtual environment and runs its tests (pytest).
#
#   python/run_tests.sh [pytest arguments]
#   python/run_tests.sh --prepare               # only (re)create the venv, then exit
#   python/run_tests.sh --prepared [pytest arguments]   # use the venv --prepare made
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

mode=full
case "${1:-}" in
  --prepare) mode=prepare; shift ;;
  --prepared) mode=prepared; shift ;;
esac

# The venv: fresh, with the test dependencies (scripts/test.sh prepares it in the background
# while the Rust tests build, then runs the rest with --prepared).
if [[ $mode != prepared ]]; then
  rm -rf "$venv"
  "$python" -m venv "$venv"
  "$venv/bin/python" -m pip install --quiet --upgrade pip
  "$venv/bin/python" -m pip install --quiet "maturin>=1.7,<2" pytest numpy matplotlib
  [[ $mode == prepare ]] && exit 0
fi
[[ -x "$venv/bin/pytest" ]] || { echo "run_tests.sh: no prepared venv at $venv (run with --prepare first)" >&2; exit 1; }

if [[ -z "${RPB_BIN:-}" ]]; then
  (cd "$root" && cargo build --release --locked --quiet)
  RPB_BIN="$root/target/release/rpb"
fi
[[ -x "$RPB_BIN" ]] || { echo "run_tests.sh: no rpb binary at $RPB_BIN" >&2; exit 1; }
export RPB_BIN

# The package itself, built by maturin from this folder into the workspace's target/ in the
# release profile, as a user's `pip install ./python` is: on the dependencies that the
# command line's build left there (python/Cargo.toml), so only pyo3 and the module compile.
"$venv/bin/python" -m pip install --quiet "$here"

cd "$here/tests"
exec "$venv/bin/pytest" -q -p no:cacheprovider "$@" .
