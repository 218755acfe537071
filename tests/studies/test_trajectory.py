"""The robot export (studies/trajectory.py): the simulate job's trajectory.json carries the controller,
the commanded and simulated grasp motion and the predicted grasp force, consistent with the trace."""

from __future__ import annotations

import json

import numpy as np
import pytest
from swabsim.cli import main
from swabsim.studies.runner import run_job

from .conftest import CENTER, FAST


@pytest.mark.parametrize("controller", ["constant-force", "velocity", "admittance"])
def test_simulate_job_writes_the_robot_trajectory(controller):
    body = {**FAST, **CENTER, "force": 0.2, "controller": controller, "dwell": 0.05, "trace_every": 0.002}
    out = run_job("simulate", body)
    doc = json.loads(out.files["trajectory.json"])
    trace = json.loads(out.files["trace.json"])
    s = out.summary
    assert doc["schema"] == "swabsim.trajectory/1" and doc["controller"]["kind"] == controller
    assert doc["controller"] == s["controller"]
    g = doc["grasp"]
    n = len(trace["t"])
    assert len(g["t_s"]) == n and len(g["simulated"]["depth_m"]) == n and len(g["predicted_force_N"]) == n
    # the grasp: grasp_start + depth * direction is node 1 of the trace (the clamp), to 1e-9 m
    grasp = np.asarray(doc["grasp_start"]) + np.outer(g["simulated"]["depth_m"], doc["direction"])
    np.testing.assert_allclose(grasp, np.asarray(trace["nodes"])[:, 0, :], atol=2e-9)
    np.testing.assert_allclose(g["predicted_force_N"], np.asarray(trace["force_depth"])[:, 1], atol=1e-9)
    assert max(g["predicted_force_N"]) <= s["max_grasp_force_N"] + 1e-9
    if controller == "constant-force":
        assert g["commanded"]["velocity_m_s"] is None and g["commanded"]["depth_m"] is None
        assert set(g["force_command_N"]) == {0.2}
    else:
        assert len(g["commanded"]["velocity_m_s"]) == n and max(map(abs, g["force_command_N"])) <= 0.2 + 1e-12
    ev = doc["events"]
    assert ev["arrival_s"] == s["time_to_reach_s"] and ev["aborted"] == s["aborted"]
    assert ev["arrival_detected_s"] == s["arrival_detected_s"]


def test_cli_robot_flag_writes_the_same_document(tmp_path, capsys):
    f = tmp_path / "robot.json"
    argv = [
        "simulate",
        "--anatomy",
        "bent_tube",
        "--start",
        "0,0,0",
        "--end",
        ",".join(map(repr, CENTER["end"])),
    ]
    rc = main(
        [
            *argv,
            "--force",
            "0.1",
            "--nodes",
            "11",
            "--time-limit",
            "0.5",
            "--controller",
            "velocity",
            "--robot",
            str(f),
            "--json",
        ]
    )
    capsys.readouterr()
    assert rc == 0
    doc = json.loads(f.read_text())
    assert doc["controller"]["kind"] == "velocity" and doc["grasp"]["commanded"]["velocity_m_s"][0] == 0.0
