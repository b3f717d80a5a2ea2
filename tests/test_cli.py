import json

import numpy as np
import pytest

from conftest import shared
from mvdhpe.cli import main
from mvdhpe.io.calibration import load_calibration
from mvdhpe.poses import load_poses

EVAL_KEYS = {"camera.rotation_deg_mean", "camera.position_mm_mean", "pcp.average", "pcp.per_actor", "mpjpe_mm"}


def test_demo_writes_results_and_scores_well(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path / "d"), "--frames", "6"]) == 0
    out = capsys.readouterr().out
    assert "PCP" in out and "MPJPE" in out and "depth point to joint" in out
    poses = load_poses(tmp_path / "d" / "poses3d.npz")
    assert poses.num_frames == 6 and len(load_calibration(tmp_path / "d" / "calibration.toml")) == 4
    assert main(["eval", str(tmp_path / "d"), str(tmp_path / "d" / "session"), "--json"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["pcp.average"] > 90.0 and 5.0 < metrics["mpjpe_mm"] < 60.0
    assert metrics["camera.rotation_deg_mean"] == pytest.approx(0.0, abs=1e-9)


def test_demo_is_deterministic(tmp_path):
    main(["-q", "demo", "--out", str(tmp_path / "a"), "--frames", "3"])
    main(["-q", "demo", "--out", str(tmp_path / "b"), "--frames", "3"])
    a, b = (load_poses(tmp_path / d / "poses3d.npz") for d in "ab")
    np.testing.assert_array_equal(a.joints, b.joints)


def test_synth_command_writes_a_session_and_preview(tmp_path, capsys):
    out = tmp_path / "g"
    assert (
        main(["synth", "--preset", "garage", "--frames", "2", "--size", "small", "--out", str(out), "--preview"]) == 0
    )
    assert (out / "preview" / "top_view.png").is_file() and (out / "cameras.toml").is_file()
    assert main(["synth", "--preset", "garage", "--frames", "2", "--size", "small", "--out", str(out)]) == 2
    assert "already holds a session" in capsys.readouterr().err
    assert main(["synth", "--preset", "gym", "--out", str(tmp_path / "x")]) == 2
    assert "unknown preset" in capsys.readouterr().err
    assert main(["bench", "association", "--session", str(out), "--json"]) == 0
    scores = json.loads(capsys.readouterr().out)
    assert {"matching.f1", "matching.precision", "matching.recall", "tracking.id_switches"} <= set(scores)
    assert 0.0 <= scores["matching.f1"] <= 1.0 and scores["rgb.matching.f1"] <= 1.0


def test_user_errors_exit_2_with_a_message(tmp_path, capsys):
    assert main(["info", str(tmp_path / "missing")]) == 2
    assert "no such file or folder" in capsys.readouterr().err
    (tmp_path / "cameras.toml").write_text("[cam_0]\nname='x'\n")
    assert main(["info", str(tmp_path)]) == 2
    assert "missing key 'size'" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["frobnicate"])
    assert exc.value.code == 2


def test_info_on_a_session(tmp_path, capsys, rng):
    from test_session import write

    write(tmp_path / "s", rng)
    assert main(["info", str(tmp_path / "s"), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["kind"] == "session" and info["frames"] == 3 and len(info["cameras"]) == 2
    assert info["cameras"][0]["depth"] and info["gt_cameras"] and info["gt_poses"] and info["persons"] == 2
    assert main(["info", str(tmp_path / "s"), "--check"]) == 0
    assert "all 12 images read" in capsys.readouterr().out
    (tmp_path / "s" / "cam1" / "color" / "000002.png").write_bytes(b"broken")
    assert main(["info", str(tmp_path / "s"), "--check"]) == 2
    assert "cannot read colour image" in capsys.readouterr().err


def test_info_and_eval_on_shelf(capsys):
    root = shared("shelf")
    assert main(["info", str(root)]) == 0
    out = capsys.readouterr().out
    assert "cameras: 5" in out and "frames:  301" in out and "3D poses yes" in out
    assert main(["eval", str(root), str(root), "--json"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert EVAL_KEYS <= set(metrics)
    assert metrics["pcp.average"] == 100.0 and metrics["mpjpe_mm"] == 0.0
    assert metrics["camera.rotation_deg_mean"] == pytest.approx(0.0, abs=1e-9)


def test_info_on_panoptic_lists_kinect_cameras(capsys):
    assert main(["info", str(shared("panoptic", "160906_band1"))]) == 0
    out = capsys.readouterr().out
    assert "10 kinect-color" in out and all(f"50_{i:02d}" in out for i in range(1, 11))
    assert "frames:  20" in out
