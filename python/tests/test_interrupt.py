"""Ctrl-C (SIGINT) while rpb.train runs with the GIL released: the run stops after the
epoch it is in, raises KeyboardInterrupt and resumes to the uninterrupted result."""

import os
import signal
import subprocess
import sys
import time

import rpb
from conftest import QUICK, cli, load_json

# Long enough that the signal, sent once epoch 10 is logged, lands well before the end even
# on a fast machine (400 epochs of the quick config take under a second here: the run
# once finished before the signal arrived).
EPOCHS = 4000

# The child restores Python's own Ctrl-C handler first: a parent started in the background
# of a non-interactive shell passes SIGINT on as ignored, and Python then installs none.
CHILD = """
import signal, sys, rpb
signal.signal(signal.SIGINT, signal.default_int_handler)
try:
    rpb.train(sys.argv[1], out=sys.argv[2], epochs=int(sys.argv[3]), progress=False)
except KeyboardInterrupt:
    sys.exit(130)
sys.exit(0)
"""


def test_sigint_stops_training_resumably(tmp_path):
    out = tmp_path / "run"
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(QUICK), str(out), str(EPOCHS)])
    log = out / "train.log"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if log.exists() and f"epoch 10/{EPOCHS}" in log.read_text():
            break
        time.sleep(0.005)
    os.kill(child.pid, signal.SIGINT)
    assert child.wait(timeout=60) == 130, "the child finished before the signal, or failed"
    stopped = load_json(out / "checkpoint.json")["epoch"]
    assert 10 <= stopped < EPOCHS
    assert "stopped: interrupted" in log.read_text()
    run = rpb.train(QUICK, out=out, epochs=EPOCHS, resume=True, progress=False)
    cli("train", QUICK, "--out", tmp_path / "whole", "--epochs", EPOCHS, "--quiet")
    assert load_json(run.best)["controller"] == load_json(tmp_path / "whole" / "best.json")["controller"]
