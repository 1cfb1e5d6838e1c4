"""What the package promises about itself."""

import subprocess
import sys

CORE = ["plant", "signals", "graph", "impedance", "law", "trial_length", "metrics", "config",
        "service", "coordinator", "simulate", "results", "bus", "storage"]


def test_the_core_and_the_in_process_simulation_import_no_network_library():
    code = ("import sys\n" + "".join(f"import dilic.agents.{m}\n" for m in CORE)
            + "bad = sorted(m for m in sys.modules if m.split('.')[0] == 'zenoh')\n"
            + "print(','.join(bad))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "", f"network modules imported by the core: {out}"


def test_installed_under_one_namespace():
    code = "import importlib.util as u; print([u.find_spec(n) is None for n in ('agents', 'protocol', 'cli')])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd="/").stdout
    assert out.strip() == "[True, True, True]"
