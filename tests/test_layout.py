"""What the package promises about itself."""

import subprocess
import sys

from pathlib import Path

CORE = sorted(p.stem for p in (Path(__file__).parent.parent / "agents" / "core").glob("*.py") if p.stem != "__init__")
IN_PROCESS = [f"core.{m}" for m in CORE] + ["config", "services.service", "services.coordinator", "services.simulate",
                                             "services.team", "results", "results.storage", "transport.bus"]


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

    root = Path(__file__).parent.parent / "agents" / "services"
    for name in sorted(p.name for p in root.glob("*.py") if p.name != "__init__.py"):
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
            assert not late, f"agents/services/{name}: {cls.name} sets attributes outside __init__: {sorted(late)}"


# The layers of dilic.agents, lowest first, and what each may import of dilic (beyond
# itself, dilic.agents.errors and the package roots). cli may import anything.
LAYERS = {
    "core": {"protocol"},
    "config": {"core", "protocol"},
    "transport": {"core", "config", "protocol"},
    "results": {"core", "config", "transport", "protocol"},
    "services": {"core", "config", "transport", "results", "protocol"},
    "studies": {"core", "config", "transport", "results", "services", "protocol"},
    "protocol": {"core"},  # the wire types of the core's own (signals); never the configuration
}
ROOT = Path(__file__).parent.parent


def _layer_of(module: str) -> str | None:
    """The layer of a dotted dilic module (None: the error root or a package root)."""
    parts = module.split(".")
    if parts[:2] == ["dilic", "protocol"]:
        return "protocol"
    if parts[:2] == ["dilic", "agents"] and len(parts) > 2 and parts[2] in LAYERS:
        return parts[2]
    return None


def _imports(path: Path, package: str):
    """(line, dotted module) for each import of dilic in a source file, relative ones resolved."""
    import ast

    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield node.lineno, a.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if node.module is None or not node.level:
                # from PKG import a, b: a and b may be modules of their own layer
                for a in node.names:
                    yield node.lineno, f"{mod}.{a.name}"
            else:
                yield node.lineno, mod


def _violations(root: Path, name: str) -> list[str]:
    bad = []
    for path in sorted((root / "agents").rglob("*.py")) + sorted((root / "protocol").rglob("*.py")):
        rel = path.relative_to(root)
        top = "protocol" if rel.parts[0] == "protocol" else "agents"
        package = ".".join(["dilic", *rel.parts[:-1]]) if top == "agents" else "dilic.protocol"
        layer = _layer_of(package)
        if layer is None:
            continue
        for line, mod in _imports(path, package):
            target = _layer_of(mod)
            if mod.startswith("dilic.") and target is not None and target != layer and target not in LAYERS[layer]:
                bad.append(f"{rel}:{line} imports {mod}: {layer} may not import {target}")
    return bad


def test_imports_point_down_only():
    """core imports nothing above it, config only the core, transport nothing of the
    services or results, results nothing of the services, and nothing imports the
    studies (only the command line runs them)."""
    assert _violations(ROOT, "agents") == []


def test_the_layer_check_names_an_upward_import(tmp_path):
    """The check above can fail: a copy of the tree with one import pointing up."""
    import shutil

    for d in ("agents", "protocol"):
        shutil.copytree(ROOT / d, tmp_path / d)
    bus = tmp_path / "agents" / "transport" / "bus.py"
    bus.write_text(bus.read_text() + "\nfrom ..services.coordinator import Coordinator\n")
    core = tmp_path / "agents" / "core" / "graph.py"
    core.write_text(core.read_text() + "\nfrom dilic.agents.results import storage\n")
    bad = _violations(tmp_path, "agents")
    assert len(bad) == 2
    assert bad[0].startswith("agents/core/graph.py:") and "core may not import results" in bad[0]
    assert "agents/transport/bus.py" in bad[1] and "dilic.agents.services.coordinator" in bad[1]
    assert "transport may not import services" in bad[1]


def test_every_package_says_what_lives_there():
    for init in sorted((ROOT / "agents").rglob("__init__.py")):
        doc = __import__("ast").get_docstring(__import__("ast").parse(init.read_text()))
        assert doc and "import" in doc, f"{init.relative_to(ROOT)}: a docstring saying what lives there and what it may import"
