"""The one-way data flow of DESIGN.md: controllers never import MuJoCo, plants never import controllers."""

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    mods = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            mods.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            mods.add(("." * node.level) + node.module)
    return mods


def test_no_controller_module_imports_mujoco_or_a_plant():
    for path in sorted((ROOT / "controllers").glob("*.py")):
        for mod in imported_modules(path):
            root = mod.lstrip(".").split(".")[0]
            assert root != "mujoco", f"{path.name} imports {mod}"
            assert not mod.lstrip(".").startswith(("quadsim.plant", "quadsim.sim", "quadsim.chardonnay_plant")), \
                f"{path.name} imports {mod}"


def test_importing_every_controller_does_not_load_mujoco():
    names = [p.stem for p in (ROOT / "controllers").glob("*.py") if p.stem != "__init__"]
    code = ("import sys, importlib\n"
            f"for n in {names!r}: importlib.import_module('controllers.' + n)\n"
            "assert 'mujoco' not in sys.modules, [m for m in sys.modules if 'mujoco' in m]\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0, res.stderr


def test_plants_never_import_controllers():
    for name in ("plant.py", "chardonnay_plant.py", "sim.py", "mismatch.py", "disturbance.py"):
        path = ROOT / "quadsim" / name
        if not path.exists():
            continue
        for mod in imported_modules(path):
            assert not mod.lstrip(".").startswith("controllers"), f"{name} imports {mod}"
