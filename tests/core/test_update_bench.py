"""``urplanner bench updates`` on small sizes: it applies, plans and removes, and writes
its section; bad sizes are refused with a message."""

from __future__ import annotations

import pytest

from urplanner_core.cli import main


@pytest.mark.slow
def test_bench_updates_writes_its_table(tmp_path, capsys):
    out = tmp_path / "bench.md"
    assert main(["bench", "updates", "--sizes", "5,20", "--out", str(out)]) == 0
    text = out.read_text()
    assert "<!-- begin bench updates -->" in text and "| 20 |" in text
    assert "(failed)" not in text  # far boxes change nothing for the plan


@pytest.mark.parametrize("sizes", ["0", "a,b", "", "5,-1"])
def test_bad_sizes_are_refused(sizes, capsys):
    assert main(["bench", "updates", "--sizes", sizes]) == 2
    assert "--sizes" in capsys.readouterr().err
