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

# Two jobs run in the background while the Rust tests build (that build is one long compile
# of rpb's own unit tests on one core most of the time, so the second core is free): the
# Python venvs (numpy for the export tests' replays, scripts/requirements-export.txt; the
# Python package's test venv, python/run_tests.sh --prepare), and the build of the
# dependent crate (tests/dependent, in target/dependent). Each writes to a log in
# target/test-logs/, which is shown if it fails.
logs=target/test-logs
mkdir -p "$logs"
# A failure in the foreground stops the background jobs too.
trap 'kill $(jobs -p) 2>/dev/null || true' EXIT
venv=target/test-venv
background() { # background NAME COMMAND...: runs COMMAND, its output into $logs/NAME.log
    local name=$1
    shift
    "$@" >"$logs/$name.log" 2>&1 &
    eval "pid_$name=$!"
}
await() { # await NAME: waits for the job NAME, and fails with its log if it failed
    local name=$1 pid_var="pid_$1"
    if ! wait "${!pid_var}"; then
        echo "test.sh: the background job '$name' failed; its output ($logs/$name.log):" >&2
        cat "$logs/$name.log" >&2
        exit 1
    fi
}
venvs() {
    [[ -x $venv/bin/python ]] || python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet --disable-pip-version-check -r scripts/requirements-export.txt
    python/run_tests.sh --prepare
}
step "in the background: the Python venvs, and the dependent crate's build (logs in $logs/)"
background venvs venvs
# tests/dependent: its own workspace and Cargo.lock, rpb by path without default features
# (so it cannot share target/release), in the dev profile in a target folder of its own.
background dependent cargo build --locked --manifest-path tests/dependent/Cargo.toml --target-dir target/dependent

step "build: unit, golden (paper code parity), numerics, CLI, export, fault and sweep tests, doctests; rpb-lapack's routines"
# The workspace's default members: rpb and crates/rpb-lapack (the BLAS/LAPACK routines
# clarabel's SDPs run on, against naive implementations). In the release profile, as
# `cargo install --path .` builds: the library and its dependencies are reused from there.
cargo test --release --locked --no-run

step "run them"
await venvs
# Naming the interpreter makes the export tests fail, rather than skip, if it does not work.
export RPB_PYTHON="$PWD/$venv/bin/python"
cargo test --release --locked

step "the golden and numerical tests again on the generic kernels (a CPU without AVX2)"
# The line above compared every kernel build this CPU runs with the generic one, and ran the
# rest on the widest.
RPB_KERNELS=generic cargo test --release --locked --test golden --test numerics

step "golden files with other sizes, seeds and horizons alone (tests/golden_extra)"
RPB_GOLDEN_DIR=tests/golden_extra cargo test --release --locked --test golden

step "a crate that depends on rpb as others would (tests/dependent)"
# It builds (above), trains, and fails unless the loss decreased; its dependency tree has no
# command-line, plotting, terminal or SDP crates.
await dependent
cargo run --locked --manifest-path tests/dependent/Cargo.toml --target-dir target/dependent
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

step "the Python package (python/): built into the venv prepared above (python/.venv-test), then pytest"
# Against the binary the tests above built (the same release profile).
RPB_BIN="$PWD/target/release/rpb" python/run_tests.sh --prepared

step "all tests passed"
