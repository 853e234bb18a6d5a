"""The command line's user errors print one clean line, however the CLI is started."""

from __future__ import annotations

import subprocess
import sys

import pytest

from urplanner_core.cli import UserError, main
from urplanner_core.errors import UserError as CoreUserError


def test_user_error_is_one_class():
    assert UserError is CoreUserError


@pytest.mark.parametrize(
    "argv",
    [
        ["bench", "planners", "--planners", "bogus"],
        ["bench", "pipeline", "--goals", "0"],
    ],
)
def test_python_dash_m_gives_the_clean_error(argv):
    proc = subprocess.run(
        [sys.executable, "-m", "urplanner_core.cli", *argv],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 2, proc.stderr
    assert "urplanner: error:" in proc.stderr and "Traceback" not in proc.stderr


def test_in_process_gives_the_same_error(capsys):
    assert main(["bench", "pipeline", "--goals", "0"]) == 2
    assert "--goals must be >= 1" in capsys.readouterr().err
