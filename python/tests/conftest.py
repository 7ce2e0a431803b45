"""Shared helpers: the repository's root, and the `colmin` command built beside the package."""

import os
import pathlib
import shutil

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


def colmin_bin():
    """The `colmin` command: $COLMIN_BIN, else the workspace's debug or release build, else PATH."""
    env = os.environ.get("COLMIN_BIN")
    if env:
        return env
    for profile in ("debug", "release"):
        p = ROOT / "target" / profile / "colmin"
        if p.exists():
            return str(p)
    return shutil.which("colmin")


@pytest.fixture(scope="session")
def colmin_cli():
    path = colmin_bin()
    if path is None:
        pytest.fail("the colmin command is not built: run `cargo build -p colmin` (scripts/test-python.sh does)")
    return path
