"""Fixtures shared by the tests: the nodswarm binary to compare with, if given."""

import os
import subprocess

import pytest


@pytest.fixture(scope="session")
def nodswarm_bin():
    """The path in $NODSWARM_BIN (the `nodswarm` binary built from the same checkout);
    the test is skipped without it."""
    path = os.environ.get("NODSWARM_BIN")
    if not path:
        pytest.skip("NODSWARM_BIN is not set: no nodswarm binary to compare with")
    if not os.access(path, os.X_OK):
        pytest.fail(f"NODSWARM_BIN={path} is not an executable")
    return path


def run_cli(binary, *args, check=True):
    """Runs the binary with `args`; its completed process (text output)."""
    done = subprocess.run([binary, *args], capture_output=True, text=True)
    if check and done.returncode != 0:
        raise AssertionError(f"{' '.join(args)} failed: {done.stderr}")
    return done
