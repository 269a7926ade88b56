#!/usr/bin/env bash
# The whole test suite, in one command (README.md's test command; .ci/run runs it after the
# formatting and lint checks). Needs the Rust toolchain and Python 3 with venv and pip; what
# the tests need from Python is installed into target/test-venv by this script, and a test
# that needs it fails, rather than skips, when it does not work.
#
#   scripts/test.sh            # everything
#
# It builds in the release profile, as `cargo install --path .` does, so that the main job's
# build (README's first set-up command) is reused rather than redone.
set -euo pipefail
cd "$(dirname "$0")/.."

start=$SECONDS
# Each step is announced with the minutes and seconds since the script started.
step() { printf '\n== [%dm%02ds] %s\n' $(((SECONDS - start) / 60)) $(((SECONDS - start) % 60)) "$*" >&2; }

step "a Python venv with numpy, for the export tests' replays (scripts/requirements-export.txt)"
venv=target/test-venv
[[ -x $venv/bin/python ]] || python3 -m venv "$venv"
"$venv/bin/pip" install --quiet --disable-pip-version-check -r scripts/requirements-export.txt
# Naming the interpreter makes the export tests fail, rather than skip, if it does not work.
export RPB_PYTHON="$PWD/$venv/bin/python"

step "unit, golden (paper code parity), numerics, CLI, export, fault and sweep tests, doctests; rpb-lapack's routines"
# The workspace's default members: rpb and crates/rpb-lapack (the BLAS/LAPACK routines
# clarabel's SDPs run on, against naive implementations).
cargo test --release --locked

step "the golden and numerical tests again on the generic kernels (a CPU without AVX2)"
# The line above compared every kernel build this CPU runs with the generic one, and ran the
# rest on the widest.
RPB_KERNELS=generic cargo test --release --locked --test golden --test numerics

step "golden files with other sizes, seeds and horizons alone (tests/golden_extra)"
RPB_GOLDEN_DIR=tests/golden_extra cargo test --release --locked --test golden

step "a crate that depends on rpb as others would (tests/dependent)"
# Its own workspace and Cargo.lock, rpb by path without default features, a plant of its own:
# it builds, trains, and fails unless the loss decreased; its dependency tree has no
# command-line, plotting, terminal or SDP crates.
# In the dev profile and the workspace's target/: it reuses the dependencies that .ci/run's
# `cargo build --no-default-features` built (a release build of its own took 5 minutes).
cargo run --locked --manifest-path tests/dependent/Cargo.toml --target-dir target
tree=$(cargo tree --locked -e normal --prefix none --manifest-path tests/dependent/Cargo.toml)
for crate in clap indicatif plotters console r-src clarabel; do
    if grep -q "^$crate v" <<<"$tree"; then
        echo "tests/dependent depends on $crate (cargo tree -e normal):" >&2
        cargo tree -e normal -i "$crate" --manifest-path tests/dependent/Cargo.toml >&2
        exit 1
    fi
done

step "the generic-plant example (examples/custom_plant.rs), then the command line on its run folder"
# Into a folder of its own: the run folder it writes (runs/custom_plant by default) is then
# evaluated, compared with the base controller and drawn by the command line, as it says.
example_runs="$PWD/target/example-runs"
rm -rf "$example_runs"
RPB_RUNS="$example_runs" cargo run --release --locked --example custom_plant
RPB_RUNS="$example_runs" target/release/rpb eval custom_plant
RPB_RUNS="$example_runs" target/release/rpb compare base custom_plant
RPB_RUNS="$example_runs" target/release/rpb plot "$example_runs/compare_custom_plant"
test -s "$example_runs/compare_custom_plant/compare.svg" && test -s "$example_runs/compare_custom_plant/delta.svg"

step "the Python package (python/): built into a fresh venv (python/.venv-test), then pytest"
# Against the binary the tests above built (the same release profile).
RPB_BIN="$PWD/target/release/rpb" python/run_tests.sh

step "all tests passed"
