"""Smoke tests of the Chardonnay scripts (headless, quick modes)."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _run(args, tmp_path):
    return subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=600,
                          env={"MUJOCO_GL": "egl", "MPLBACKEND": "Agg", "CI": "1", "OMP_NUM_THREADS": "1",
                               "PATH": "/usr/bin:/bin"})


def test_chardonnay_script_quick(tmp_path):
    out = tmp_path / "c"
    r = _run(["scripts/chardonnay.py", "--scenario", "chardonnay", "--quick", "--out", str(out)], tmp_path)
    assert r.returncode == 0, r.stderr
    for ext in ("npz", "png", "rrd"):
        assert (out / f"chardonnay.{ext}").stat().st_size > 1000
    summary = json.loads((out / "summary.json").read_text())
    assert summary[0]["scenario"] == "chardonnay" and 0 <= summary[0]["kept_percent"] <= 100
    from quadsim.trajectory import Trajectory

    traj = Trajectory.load(out / "chardonnay.npz")
    assert traj.kind == "chardonnay" and traj.fine is not None and traj.steps == 5
    # the recording is whole and holds the cup, its liquid and the spill series
    rerun = ROOT / ".venv" / "bin" / "rerun"
    if rerun.exists():
        env = {"CI": "1", "PATH": "/usr/bin:/bin"}
        v = subprocess.run([str(rerun), "rrd", "verify", str(out / "chardonnay.rrd")], capture_output=True,
                           text=True, env=env)
        assert v.returncode == 0, v.stderr
        s = subprocess.run([str(rerun), "rrd", "stats", str(out / "chardonnay.rrd")], capture_output=True,
                           text=True, env=env)
        for entity in ("/world/cup/rod", "/world/liquid", "/spill/level_percent", "/world/drone"):
            assert entity in s.stdout + s.stderr


def test_bench_nlmpc_smoke(tmp_path):
    r = _run(["scripts/bench_nlmpc.py", "--scenario", "chardonnay", "--repeat", "1", "--steps", "2", "--quick",
              "--out", str(tmp_path)], tmp_path)
    assert r.returncode == 0, r.stderr
    rows = json.loads((tmp_path / "bench_nlmpc.json").read_text())
    assert rows[0]["first_s"] > 0 and rows[0]["median_ms"] > 0
