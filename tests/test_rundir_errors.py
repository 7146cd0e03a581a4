"""A run directory that cannot be made is a one-line error before anything runs (exit 2)."""

from __future__ import annotations

import subprocess
import sys

import pytest


@pytest.mark.parametrize("command", [["sim", "circle"], ["fly", "circle", "--no-zenoh"]])
def test_run_directory_under_a_file_is_a_clear_error(tmp_path, command):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    proc = subprocess.run([sys.executable, "-m", "quadsil", *command, "--out",
                           str(blocker / "run")], capture_output=True, text=True,
                          timeout=120)  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().splitlines() == [
        f"quadsil: error: cannot create the run directory {blocker / 'run'}: Not a directory"
    ]
    assert blocker.read_text() == "not a directory"  # nothing touched
