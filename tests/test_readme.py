"""The README's Python API block runs as written, and prints what its comments promise."""

from __future__ import annotations

import csv
import re
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).parent.parent


def test_the_python_api_block_of_the_readme_runs(tmp_path, monkeypatch, capsys):
    text = (ROOT / "README.md").read_text()
    section = text[text.index("## Python API"):]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "examples").symlink_to(ROOT / "examples")
    ns: dict = {}
    exec(compile(code, "README.md", "exec"), ns)
    out = capsys.readouterr().out.splitlines()
    folder = tmp_path / "runs" / "api-demo"
    assert (folder / "plots" / "error_per_iteration.png").exists()
    table = list(csv.DictReader(open(folder / "metrics.csv")))
    # every line it prints, against metrics.csv (read here without dilic)
    assert out[0] == "3 [1, 2] urdf"  # the values the block's comment promises
    S_3 = {int(r["samples"]) for r in table if r["iteration"] == "3"}
    assert len(S_3) == 1 and out[1] == f"({S_3.pop()}, 3)", out  # (samples, n)
    summary = out[2:-1]
    assert len(summary) == 2, out  # one line per agent
    for i, line in zip((1, 2), summary):
        mine = [r for r in table if r["agent"] == str(i) and r["status"] == "complete"]
        first, last = float(mine[0]["gamma_rms"]), float(mine[-1]["gamma_rms"])
        assert line == f"{i} {first} {last} {last / first}", (line, first, last)
    kinds = Counter(r["status"].split(":")[0] for r in table if r["agent"] == "1" and r["status"] != "complete")
    assert out[-1] == str(dict(kinds)), out  # early ends by cause, {} if none
    # the values it leaves: one dict per metrics.csv row; agent 2's rms gamma per iteration
    assert len(ns["rows"]) == len(table) == 3 * 2
    assert [r["gamma_rms"] for r in ns["rows"]] == [float(r["gamma_rms"]) for r in table]
    assert list(ns["k"]) == [1, 2, 3]
    assert list(ns["rms"]) == [float(r["gamma_rms"]) for r in table if r["agent"] == "2"]
