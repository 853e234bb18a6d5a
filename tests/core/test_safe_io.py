"""Bounded input reads (issue 23): regular files only, never more than the limit, refused
with a message; atomic writes that leave nothing behind when the disk is full."""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from urplanner_core import safe_io
from urplanner_core.errors import UserError
from urplanner_core.safe_io import (
    InputFileError,
    OutputFileError,
    check_output_dir,
    check_regular_file,
    read_bytes_bounded,
    read_text_bounded,
    size_text,
    write_atomically,
)


def _in_subprocess(code: str, *args: object) -> dict[str, object]:
    """Run ``code`` (it prints one JSON object) in a fresh interpreter with a timeout, so a
    read that blocks fails the test instead of hanging it."""
    proc = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code), *map(str, args)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def test_fifo_is_refused_before_it_is_opened(tmp_path):
    fifo = tmp_path / "scene.yaml"
    os.mkfifo(fifo)
    out = _in_subprocess(
        """
        import json, sys
        from urplanner_core.safe_io import InputFileError, read_bytes_bounded
        try:
            read_bytes_bounded(sys.argv[1], "scene")
        except InputFileError as exc:
            print(json.dumps({"error": str(exc)}))
        """,
        fifo,
    )
    assert out["error"] == (
        f"{fifo}: scene is not a regular file (a FIFO): refused, reading it could block or "
        "never end"
    )


def test_a_path_swapped_for_a_fifo_after_the_stat_is_refused_on_the_open_file(tmp_path):
    """The stat said "regular file" (patched here); the opened file's fstat says FIFO, and
    the non-blocking open returned at once."""
    fifo = tmp_path / "policy.pt"
    os.mkfifo(fifo)
    out = _in_subprocess(
        """
        import json, sys
        from urplanner_core import safe_io
        safe_io.check_regular_file = lambda path, what, limit: 0
        try:
            with safe_io.open_bounded(sys.argv[1], "policy file", 100):
                pass
        except safe_io.InputFileError as exc:
            print(json.dumps({"error": str(exc)}))
        """,
        fifo,
    )
    assert out["error"].startswith(f"{fifo}: policy file is not a regular file (a FIFO)")


@pytest.mark.parametrize(
    ("path", "fragment"),
    [
        ("/dev/zero", "is not a regular file (a character device)"),
        ("/dev/null", "is not a regular file (a character device)"),
        ("/", "is a directory, not a file"),
    ],
)
def test_devices_and_directories_are_refused(path, fragment):
    with pytest.raises(InputFileError) as info:
        read_bytes_bounded(path, "scene")
    assert str(info.value).startswith(f"{path}: scene {fragment}")
    assert isinstance(info.value, UserError)


def test_the_limit_is_checked_before_reading(tmp_path):
    path = tmp_path / "big.yaml"
    path.touch()
    os.truncate(path, safe_io.TEXT_LIMIT + 1)  # sparse: no disk used
    with pytest.raises(InputFileError) as info:
        read_bytes_bounded(path, "scene")
    assert str(info.value) == (
        f"{path}: scene is too large: 64.0 MiB (67,108,865 bytes); the limit for a scene is "
        "64 MiB"
    )
    assert check_regular_file(path, "scene", safe_io.TEXT_LIMIT + 1) == safe_io.TEXT_LIMIT + 1


def test_exactly_the_limit_is_read(tmp_path):
    path = tmp_path / "x"
    path.write_bytes(b"a" * 10)
    assert read_bytes_bounded(path, "x", 10) == b"a" * 10
    too_large = r"x is too large: 10 B \(10 bytes\); the limit for a x is 9 B"
    with pytest.raises(InputFileError, match=too_large):
        read_bytes_bounded(path, "x", 9)


def test_a_file_that_reports_size_zero_is_read_only_to_the_limit():
    # /proc files say st_size 0 but hold more: reading stops one byte past the limit.
    maps = Path("/proc/self/maps")
    assert os.stat(maps).st_size == 0
    with pytest.raises(InputFileError, match="more than 16 B, the limit for a maps file"):
        read_bytes_bounded(maps, "maps file", 16)
    assert len(read_bytes_bounded(maps, "maps file", 1 << 24)) > 16


def test_missing_file_stays_an_oserror(tmp_path):
    with pytest.raises(FileNotFoundError):
        read_bytes_bounded(tmp_path / "absent", "scene")


def test_text_that_is_not_utf8_names_the_byte(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_bytes(b"name: \xff\n")
    with pytest.raises(InputFileError, match=r"scene is not UTF-8 text \(byte 6: b'\\xff'\)"):
        read_text_bounded(path, "scene")


def test_size_text():
    assert [size_text(n) for n in (5, 2048, 3 << 19, 64 << 20, 5 << 30)] == [
        "5 B", "2 KiB", "1.5 MiB", "64 MiB", "5 GiB",
    ]  # fmt: skip


def test_a_full_disk_leaves_no_temporary_file_and_the_target_intact(tmp_path):
    target = tmp_path / "checkpoint.pt"
    target.write_bytes(b"previous")

    def write(tmp: Path) -> None:
        tmp.write_bytes(b"half a checkpo")
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(OutputFileError) as info:
        write_atomically(target, write, "training checkpoint")
    assert str(info.value).startswith(
        f"{target}: cannot write the training checkpoint: No space left on device ("
    )
    assert f"free on {tmp_path})" in str(info.value)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.pt"]
    assert target.read_bytes() == b"previous"


def test_torch_save_runtime_error_is_a_write_failure(tmp_path):
    def write(tmp: Path) -> None:
        tmp.write_bytes(b"x" * 258)
        raise RuntimeError("[enforce fail at inline_container.cc:603] . unexpected pos 258")

    with pytest.raises(OutputFileError, match="unexpected pos 258"):
        write_atomically(tmp_path / "p.pt", write, "policy file")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("out", "fragment"),
    [
        (lambda d: d / "file", "file: --out exists and is not a directory"),
        (lambda d: Path("/dev/null"), "/dev/null: --out exists and is not a directory"),
        (lambda d: d / "file" / "lib", "cannot create the library folder: "),
    ],
)
def test_output_dir_that_cannot_be_one(tmp_path, out, fragment):
    (tmp_path / "file").write_text("keep")
    with pytest.raises(UserError, match=fragment):
        check_output_dir(out(tmp_path), "library folder")
    assert (tmp_path / "file").read_text() == "keep"
    check_output_dir(tmp_path / "new" / "lib", "library folder")
    assert not (tmp_path / "new").exists()
