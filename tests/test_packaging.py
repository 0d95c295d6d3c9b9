"""The models are found from a wheel as well as from the source tree / editable install."""

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_models_found_in_the_source_tree():
    from quadsim.assets import model_path

    assert model_path("planar_quadrotor.xml").is_file()


@pytest.mark.slow
def test_wheel_carries_the_models_and_finds_them(tmp_path):
    pytest.importorskip("hatchling")
    res = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                          "-q", "-w", str(tmp_path), str(ROOT)], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-2000:]
    wheel = next(tmp_path.glob("quadsim-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    assert "quadsim/models/planar_quadrotor.xml" in names
    assert "controllers/riccati.py" in names
    target = tmp_path / "site"
    with zipfile.ZipFile(wheel) as z:
        z.extractall(target)
    code = ("import quadsim.assets as a; p = a.model_path('planar_quadrotor.xml');"
            f"assert str(p).startswith({str(target)!r}), p; print(p)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path,
                         env={"PYTHONPATH": str(target), "PATH": "/usr/bin:/bin"})
    assert res.returncode == 0, res.stderr
