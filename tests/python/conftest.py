"""Shared fixtures for walker's Python checks: the walker binary and a tiny trained run.

Run by `cargo test --release` (the test `python_bridges` in tests/bridges.rs), which sets
WALKER_BIN; or by hand: `WALKER_BIN=target/release/walker python -m pytest tests/python -q`.
"""

import os
import subprocess
from pathlib import Path

import pytest

# A small, fast config (tests/support.rs's TINY): 2 envs x 64 steps per update.
TINY = """
algo = "ppo"
[run]
name = "tiny"
seed = 3
total_steps = 512
envs = 2
threads = 1
checkpoint_every = 2
return_window = 5
[policy]
hidden = [16, 16]
value_hidden = [16, 16]
[ppo]
steps_per_env = 64
epochs = 2
minibatches = 4
"""


def walker_bin():
    path = os.environ.get("WALKER_BIN", "target/release/walker")
    return str(Path(path).resolve())


def walker(*args, cwd, check=True):
    """Runs walker; returns the CompletedProcess (text mode)."""
    p = subprocess.run([walker_bin(), *map(str, args)], cwd=cwd, capture_output=True, text=True)
    if check and p.returncode != 0:
        raise AssertionError(f"walker {args} exited {p.returncode}:\n{p.stdout}\n{p.stderr}")
    return p


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory):
    """A finished tiny run: its directory (runs/tiny) inside a temp dir."""
    d = tmp_path_factory.mktemp("tiny")
    (d / "tiny.toml").write_text(TINY)
    walker("train", "--config", "tiny.toml", cwd=d)
    return d / "runs" / "tiny"


@pytest.fixture(scope="session")
def tiny_shared_run(tmp_path_factory):
    """The same tiny run with the shared network (`[policy] shared = true`): runs/tiny."""
    d = tmp_path_factory.mktemp("tiny-shared")
    (d / "tiny.toml").write_text(TINY.replace("value_hidden = [16, 16]", "shared = true"))
    walker("train", "--config", "tiny.toml", cwd=d)
    return d / "runs" / "tiny"
