"""The suite cannot hang: pytest.ini gives every test a timeout, and a test that hangs ends
the run with the stack of every thread (pytest-timeout's thread method, which also stops a
test blocked inside C, e.g. an executor's rcl_wait)."""

from __future__ import annotations

import configparser
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_every_test_has_a_timeout_of_minutes():
    ini = configparser.ConfigParser()
    ini.read(ROOT / "pytest.ini")
    assert 60 <= int(ini["pytest"]["timeout"]) <= 600
    assert ini["pytest"]["timeout_method"] == "thread"


def test_a_hung_test_fails_with_the_stack_of_every_thread(tmp_path):
    (tmp_path / "test_hangs.py").write_text(
        "import threading, time\n\n"
        "def test_hangs():\n"
        "    helper = threading.Thread(target=time.sleep, args=(600,), name='helper')\n"
        "    helper.daemon = True\n"
        "    helper.start()\n"
        "    threading.Event().wait()\n"
    )
    (tmp_path / "pytest.ini").write_text("[pytest]\ntimeout = 2\ntimeout_method = thread\n")
    run = subprocess.run(
        [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", str(tmp_path)],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    out = run.stdout + run.stderr
    assert run.returncode != 0, out
    assert "Timeout" in out
    assert "Stack of helper" in out and "Stack of MainThread" in out, out
    assert "in test_hangs" in out
