"""What the package promises about itself."""

import subprocess
import sys

from pathlib import Path

CORE = sorted(p.stem for p in (Path(__file__).parent.parent / "agents" / "core").glob("*.py") if p.stem != "__init__")
IN_PROCESS = [f"core.{m}" for m in CORE] + ["config", "service", "coordinator", "simulate", "results", "bus", "storage"]


def test_the_core_and_the_in_process_simulation_import_no_network_library():
    code = ("import sys\n" + "".join(f"import dilic.agents.{m}\n" for m in IN_PROCESS)
            + "bad = sorted(m for m in sys.modules if m.split('.')[0] == 'zenoh')\n"
            + "print(','.join(bad))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "", f"network modules imported by the core: {out}"


def test_installed_under_one_namespace():
    code = "import importlib.util as u; print([u.find_spec(n) is None for n in ('agents', 'protocol', 'cli')])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd="/").stdout
    assert out.strip() == "[True, True, True]"


def test_the_pure_core_reads_no_file_and_imports_no_service_transport_or_results():
    """dilic.agents.core (arm models, law, kernels, impedance, graph, signals, trial
    lengths, ends, metrics, tables) is the law and its model alone: what it imports
    of dilic is itself, the errors and the protocol's types."""
    code = ("import sys\n" + "".join(f"import dilic.agents.core.{m}\n" for m in CORE)
            + "print(','.join(sorted(m for m in sys.modules if m.startswith('dilic.'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    allowed = ("dilic.agents.core", "dilic.agents.errors", "dilic.protocol")
    assert [m for m in out.split(",") if m != "dilic.agents" and not m.startswith(allowed)] == []
    root = Path(__file__).parent.parent / "agents" / "core"
    for m in CORE:
        src = (root / f"{m}.py").read_text()
        for io in ("open(", ".read_text(", ".write_text(", "np.save", "np.load(", "import os", "import socket"):
            assert io not in src, f"agents/core/{m}.py: {io}"


def test_the_services_are_built_whole_no_attribute_is_born_outside_init():
    """Every attribute of the agent service's and coordinator's classes is set in
    __init__: an object is fully configured once built."""
    import ast

    root = Path(__file__).parent.parent / "agents"
    for name in ("service.py", "coordinator.py", "node.py", "team.py"):
        tree = ast.parse((root / name).read_text())
        for cls in [n for n in tree.body if isinstance(n, ast.ClassDef)]:
            born: dict[str, set[str]] = {}
            for fn in [n for n in cls.body if isinstance(n, ast.FunctionDef)]:
                for node in ast.walk(fn):
                    targets = node.targets if isinstance(node, ast.Assign) else (
                        [node.target] if isinstance(node, (ast.AnnAssign, ast.AugAssign)) else [])
                    for t in targets:
                        for e in ast.walk(t):
                            if isinstance(e, ast.Attribute) and isinstance(e.value, ast.Name) and e.value.id == "self":
                                born.setdefault(fn.name, set()).add(e.attr)
            init = born.pop("__init__", set())
            late = {(f, a) for f, attrs in born.items() for a in attrs if a not in init}
            assert not late, f"agents/{name}: {cls.name} sets attributes outside __init__: {sorted(late)}"
