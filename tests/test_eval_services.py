"""The plug-in experiment through the services: frames turned into a Recording (by hand),
and ``racon eval --plug-in`` on a real retriever and controller on loopback."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from racon.api.v1 import controller_pb2 as pb
from racon.cli import app
from racon.eval.remote import recording
from racon.rl.checkpoint import load_policy
from racon.sim.humanoid import layout

SHIPPED = "models/racon/last.safetensors"


def _frame(t: int, respawned: bool = False, database: str = "locomotion") -> pb.CharacterFrame:
    nb = layout().num_bodies
    return pb.CharacterFrame(
        root_position_m=[0.1 * t, 0.0, 0.9],
        root_orientation_wxyz=[1.0, 0.0, 0.0, 0.0],
        root_velocity_mps=[3.0, 0.0, 0.0],
        root_angular_velocity_radps=[0.0, 0.0, 0.5],
        joint_angles_rad=[0.0] * 28,
        body_positions_m=[0.5] * (nb * 3),
        reference=pb.ReferencePose(
            root_position_m=[0.0, 0.0, 0.9],
            root_orientation_wxyz=[1.0, 0.0, 0.0, 0.0],
            joint_angles_rad=[0.0] * 28,
        ),
        respawned=respawned,
        goal=pb.GoalEcho(direction_rad=np.pi / 2, speed_mps=2.0, database=database),
    )


def test_frames_become_a_recording_with_the_served_course():
    names = ("locomotion", "zombie")
    upright = [_frame(t) for t in range(5)]
    falls = [_frame(0), _frame(1, database="zombie"), _frame(2, respawned=True)]
    falls += [_frame(3), _frame(4)]
    rec, served = recording([upright, falls], names, "database_switch")
    assert rec.fell_at.tolist() == [-1, 2]
    assert rec.lengths.tolist() == [5, 3]
    # The respawned frame holds the new pose, not the fall: it is no longer the episode.
    assert rec.alive[:, 1].tolist() == [True, True, False, False, False]
    assert rec.alive[:, 0].all()
    assert served.database[:, 1].tolist() == [0, 1, 0, 0, 0]
    np.testing.assert_allclose(rec.commanded[0, 0], [0.0, 2.0], atol=1e-12)
    np.testing.assert_allclose(rec.actual[0, 0], [3.0, 0.0])
    assert np.isnan(rec.reference).all()  # frames carry no reference velocity
    # The discriminator state reads the streamed angular velocity (columns 7:10).
    np.testing.assert_allclose(rec.states[0, 0, 7:10], [0.0, 0.0, 0.5])
    assert rec.states[0, 0, 0] == pytest.approx(0.9)
    assert rec.tilt_deg[0, 0] == pytest.approx(0.0)


@pytest.mark.e2e
def test_eval_plugs_zombie_in_through_post_databases(tmp_path):
    out = tmp_path / "plugin.json"
    args = ["eval", SHIPPED, "--course", "database_switch", "--database", "locomotion"]
    args += ["--database", "zombie", "--plug-in", "zombie", "--episodes", "2", "--seconds", "3"]
    result = CliRunner().invoke(app, [*args, "--out", str(out)])
    assert result.exit_code == 0, result.output
    report = json.loads(out.read_text())
    (plugged,) = report["through_services"]["plugged_in"]
    assert plugged["name"] == "zombie" and plugged["http_status"] == 201
    assert 0.0 < plugged["served_after_s"] < 120.0
    # The segments come from the goal echoes: the controller accepted (served) zombie goals.
    assert [s["database"] for s in report["segments"]] == ["locomotion", "zombie", "locomotion"]
    # Both start upright, and the frames carry the reference they follow: its tilt is measured.
    assert 0.0 <= report["segments"][0]["reference_tilt_max_deg_median"] < 90.0
    assert report["episodes"] == 2 and 0.0 <= report["trate"] <= 1.0
    # One record per fall, with the goal change it came after.
    assert len(report["falls"]) == round(report["trate"] * report["episodes"])
    assert all(0 <= f["s_after_goal_change"] <= f["at_s"] <= 3.0 for f in report["falls"])
    assert report["mve_mps"] is not None and report["mve_reference_mps"] is None
    assert report["policy_version"] == load_policy(SHIPPED).version  # the physics policy served


@pytest.mark.parametrize(
    ("plug", "message"),
    [("cartwheel", "does not use"), ("locomotion", "must be preloaded")],
)
def test_eval_refuses_a_plug_in_outside_the_course_or_first(plug, message):
    args = ["eval", SHIPPED, "--course", "database_switch", "--database", "locomotion"]
    args += ["--database", "zombie", "--plug-in", plug]
    result = CliRunner().invoke(app, args)
    assert result.exit_code != 0
    assert message in result.output


def test_the_segment_table_shows_the_references_tilt_where_it_was_measured():
    from racon.eval.report import segment_table

    seg = {"database": "cartwheel", "start_s": 6.7, "end_s": 13.3, "alive_at_start": 48,
           "falls": 48, "tilt_max_deg_median": 97.4,
           "fid": {"encoder": {"cartwheel": 12.0}}}  # fmt: skip
    measured = {**seg, "reference_tilt_max_deg_median": 80.0}
    rows = segment_table({"databases": ["cartwheel"], "segments": [measured, seg]})
    assert rows[2] == "| cartwheel 7–13 s | 48 | 48 | 97° | 80° | 12.0 |"
    assert rows[3] == "| cartwheel 7–13 s | 48 | 48 | 97° | – | 12.0 |"  # a file from before


def test_the_report_says_how_a_database_was_plugged_in():
    from racon.eval.report import plugged_note

    assert plugged_note({"segments": []}) == []
    (line, _) = plugged_note(
        {
            "through_services": {
                "plugged_in": [{"name": "zombie", "http_status": 201, "served_after_s": 1.93}]
            }
        }
    )
    assert "`zombie` registered with `POST /databases` (HTTP 201)" in line
    assert "1.9 s later" in line
