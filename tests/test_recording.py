"""Rerun recordings: the file verifies, and reads back with the expected entities and counts."""

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

import quadsim
from quadsim.plots import plot_trajectory


def rows_per_entity(path):
    counts = {}
    store = RrdReader(path).stream().collect()
    for c in store.stream().to_chunks():
        if c.is_static:
            counts.setdefault(c.entity_path, 0)
            continue
        counts[c.entity_path] = counts.get(c.entity_path, 0) + c.num_rows
    return counts


def rerun_cli():
    exe = Path(sys.executable).with_name("rerun")
    return str(exe) if exe.exists() else shutil.which("rerun")


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    d = tmp_path_factory.mktemp("rec")
    path = d / "hover.rrd"
    traj = quadsim.simulate("hover", disturbance=True, seed=1, duration=2.5, record=path)
    return path, traj


def test_streamed_recording_has_every_entity_and_sample(recorded):
    path, traj = recorded
    counts = rows_per_entity(path)
    n = traj.steps + 1
    for name in ("x", "vx", "y", "vy", "theta", "omega"):
        assert counts[f"/states/{name}"] == n
    for name in ("u1", "u2"):
        assert counts[f"/controls/{name}"] == n and counts[f"/applied/{name}"] == n
    assert counts["/world/drone"] == n
    assert counts["/world/drone/thrust"] == n
    for static in ("/world/drone/body", "/world/drone/rotors", "/world/reference"):
        assert static in counts
    assert counts["/world/kicks"] == len(traj.kick_steps) == 3
    assert counts["/events"] == 3
    assert counts["/world/path"] >= 1


def test_rerun_verifies_streamed_and_post_hoc_recordings(recorded, tmp_path):
    path, traj = recorded
    again = quadsim.record(traj, tmp_path / "again.rrd")
    assert rows_per_entity(again)["/states/theta"] == traj.steps + 1
    exe = rerun_cli()
    if exe is None:
        pytest.skip("rerun CLI not installed")
    res = subprocess.run([exe, "rrd", "verify", str(path), str(again)], capture_output=True, text=True,
                         env={"CI": "1", "PATH": "/usr/bin:/bin"})
    assert res.returncode == 0, res.stderr


def test_unwritable_recording_path_fails_before_the_run(tmp_path):
    with pytest.raises(OSError, match="does not exist"):
        quadsim.simulate("hover", record=tmp_path / "missing" / "x.rrd")


def test_plot_writes_a_png(recorded, tmp_path):
    _, traj = recorded
    out = tmp_path / "p.png"
    plot_trajectory(traj, out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 20_000


def test_planned_horizon_is_drawn_and_other_plan_attributes_are_ignored(tmp_path):
    class Planner:
        def __init__(self, plan):
            self.plan = plan

        def __call__(self, z, i):
            return np.array([2.943, 2.943])

    good = np.zeros((11, 6))
    good[:, 2] = np.linspace(0, 1, 11)
    path = tmp_path / "plan.rrd"
    quadsim.simulate("hover", controller=Planner(good), duration=0.2, record=path)
    assert rows_per_entity(path)["/world/plan"] == 20
    for odd in [(3, np.zeros((5, 6)), np.zeros((4, 2))), "not a plan", np.zeros((4, 3))]:
        path = tmp_path / "odd.rrd"
        traj = quadsim.simulate("hover", controller=Planner(odd), duration=0.2, record=path)
        assert traj.ok and "/world/plan" not in rows_per_entity(path)
