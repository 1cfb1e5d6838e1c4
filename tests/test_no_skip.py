"""DILIC_NO_SKIP=1 (make test, CI): a skip of a promised feature fails the run (tests/conftest.py)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

SKIPPING = {
    "test_module_skip.py": 'import pytest\npytest.importorskip("no_such_module_of_dilic")\n\n\ndef test_x():\n    pass\n',
    "test_skips.py": (
        "import pytest\n\n\n"
        "def test_skip_in_a_test():\n    pytest.skip(\"openssl is needed\")\n\n\n"
        "@pytest.mark.skipif(True, reason=\"a marker's skip\")\ndef test_marker():\n    pass\n\n\n"
        "@pytest.mark.xfail(reason=\"known\")\ndef test_xfail():\n    assert False\n\n\n"
        "def test_passes():\n    pass\n"),
}


def pytest_in(folder: Path, *files: str, **env: str) -> subprocess.CompletedProcess:
    environ = {k: v for k, v in os.environ.items() if k not in ("DILIC_NO_SKIP", "DILIC_ALLOW_SKIP")}
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rA", *files],
                          cwd=folder, env={**environ, **env}, capture_output=True, text=True, timeout=120)


def test_a_skip_fails_the_run_under_dilic_no_skip_and_only_then(tmp_path):
    shutil.copy(Path(__file__).parent / "conftest.py", tmp_path / "conftest.py")
    for name, text in SKIPPING.items():
        (tmp_path / name).write_text(text)
    plain = pytest_in(tmp_path)
    assert plain.returncode == 0, plain.stdout
    assert "1 passed, 3 skipped, 1 xfailed" in plain.stdout, plain.stdout
    strict = pytest_in(tmp_path, DILIC_NO_SKIP="1")
    assert strict.returncode == 1, strict.stdout
    out = " ".join(strict.stdout.split())
    assert "FAILED test_skips.py::test_skip_in_a_test" in out and "ERROR test_skips.py::test_marker" in out, out
    assert "skipped under DILIC_NO_SKIP=1" in out and "openssl is needed" in out, out
    assert "test_module_skip.py: Skipped: could not import 'no_such_module_of_dilic'" in out, out
    assert "XFAIL test_skips.py::test_xfail" in out and "PASSED test_skips.py::test_passes" in out, out
    # a module's skip alone fails the run too (nothing else collected)
    alone = pytest_in(tmp_path, "test_module_skip.py", DILIC_NO_SKIP="1")
    assert alone.returncode == 1, alone.stdout
    # DILIC_NO_SKIP=0 is the variable unset; an allowed reason stays a skip
    assert pytest_in(tmp_path, DILIC_NO_SKIP="0").returncode == 0
    allowed = pytest_in(tmp_path, DILIC_NO_SKIP="1",
                        DILIC_ALLOW_SKIP="openssl is needed, a marker's skip, no_such_module_of_dilic")
    assert allowed.returncode == 0, allowed.stdout
