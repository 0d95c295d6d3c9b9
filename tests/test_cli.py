"""The CLI: the same API from a shell, clear errors, nothing lost."""

import json
import subprocess
import sys

import pytest

from quadsim.cli import main


def test_list_names_every_available_scenario(capsys):
    import quadsim

    assert main(["list"]) == 0
    out = capsys.readouterr().out.split()
    assert out == quadsim.scenario_names() and "hover" in out


def test_unknown_scenario_exits_2_and_lists_valid_names(capsys):
    assert main(["run", "not_a_task"]) == 2
    err = capsys.readouterr().err
    assert "unknown scenario 'not_a_task'" in err and "hover" in err


def test_unwritable_output_is_reported_before_the_run(tmp_path, capsys):
    out = tmp_path / "nope" / "x.npz"
    assert main(["run", "hover", "--out", str(out)]) == 2
    captured = capsys.readouterr()
    assert "does not exist" in captured.err and "steps in" not in captured.out


def test_malformed_mismatch_exits_2(capsys):
    assert main(["run", "hover", "--mismatch", "mass=heavy"]) == 2
    assert "not a number" in capsys.readouterr().err


def test_run_writes_every_output(tmp_path, capsys):
    files = {k: tmp_path / f"h.{k}" for k in ("rrd", "png", "npz", "json")}
    code = main(["run", "hover", "--duration", "1", "--disturbance", "--seed", "4", "--mismatch", "mass=1.1",
                 "--record", str(files["rrd"]), "--plot", str(files["png"]), "--out", str(files["npz"]),
                 "--json", str(files["json"])])
    assert code == 0
    out = capsys.readouterr().out
    assert "mismatch mass=1.1" in out and "scenario" in out  # summary table
    for f in files.values():
        assert f.stat().st_size > 0
    data = json.loads(files["json"].read_text())
    assert data["summary"]["mismatch"]["mass"] == 1.1 and data["summary"]["steps"] == 100
    assert data["evaluation"]["passed"] is False  # a heavier drone does not hover open loop


def test_module_entry_point_runs():
    res = subprocess.run([sys.executable, "-m", "quadsim", "list"], capture_output=True, text=True)
    assert res.returncode == 0 and "hover" in res.stdout


def test_demo_leaves_recordings_plots_summary_and_report(tmp_path):
    assert main(["demo", "--out", str(tmp_path), "--only", "hover"]) == 0
    for suffix in ("rrd", "png", "npz", "json"):
        assert (tmp_path / f"hover.{suffix}").stat().st_size > 0
    rows = json.loads((tmp_path / "summary.json").read_text())
    assert rows[0]["scenario"] == "hover" and rows[0]["passed"] is True
    assert "hover" in (tmp_path / "report.html").read_text()


def test_bench_sim_script_smoke(capsys):
    from support import load_script

    speeds = load_script("bench_sim").main(["--repeat", "1", "--duration", "0.5"])
    assert set(speeds) == {("mujoco", False), ("mujoco", True), ("model", False), ("model", True)}
    assert all(v > 0 for v in speeds.values())
    assert "x real time" in capsys.readouterr().out
