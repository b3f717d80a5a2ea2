"""``mvdhpe run`` never trusts a stale result and owns its output folder."""

import json
import random
import shutil
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

import mvdhpe
from mvdhpe.cli import main
from mvdhpe.io.keypoints2d import Detections2D
from mvdhpe.io.labels import load_labels
from mvdhpe.io.lock import LOCK_FILE, folder_lock
from mvdhpe.io.session import load_session, save_session_keypoints
from mvdhpe.pipeline import STAGES
from mvdhpe.poses import load_poses

RUN_STAGES = set(STAGES) - {"detect", "synchronise"}  # own detections, synchronised cameras


def run(session, out, capsys) -> tuple[set[str], str]:
    """``mvdhpe run`` (must exit 0): the stages it ran (not skipped) and what it printed."""
    assert main(["run", str(session), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    lines = [line.split(maxsplit=1) for line in printed.splitlines() if line.startswith("  ")]
    ran = {words[0] for words in lines if words[0] in STAGES and "skipped" not in words[1]}
    return ran, printed


def copy(session, dest):
    return shutil.copytree(session, dest)


def trc_files(out) -> list[str]:
    return sorted(p.name for p in (out / "trc").iterdir())


def assert_same_poses(a, b):
    with np.load(a) as x, np.load(b) as y:
        assert sorted(x.files) == sorted(y.files)
        for key in x.files:
            np.testing.assert_array_equal(x[key], y[key])


def test_a_changed_depth_or_colour_frame_reruns_the_stages(office_small, office_run, tmp_path, capsys):
    session, out = copy(office_small, tmp_path / "s"), copy(office_run, tmp_path / "r")
    assert run(session, out, capsys)[0] == set()  # a copy with the same files is up to date
    depth = session / "kinect_1" / "depth" / "000003.png"
    cv2.imwrite(str(depth), np.zeros_like(cv2.imread(str(depth), cv2.IMREAD_UNCHANGED)))
    assert run(session, out, capsys)[0] == RUN_STAGES
    color = session / "kinect_2" / "color" / "000005.jpg"
    image = cv2.imread(str(color))
    cv2.imwrite(str(color), 255 - image)
    assert run(session, out, capsys)[0] == RUN_STAGES


def test_another_mvdhpe_version_or_source_reruns_every_stage(office_small, office_run, tmp_path, capsys, monkeypatch):
    import mvdhpe.pipeline

    out = copy(office_run, tmp_path / "r")
    assert run(office_small, out, capsys)[0] == set()
    monkeypatch.setattr(mvdhpe.pipeline, "code_digest", lambda: "another version or source")
    assert run(office_small, out, capsys)[0] == RUN_STAGES  # results of other code are not trusted
    assert run(office_small, out, capsys)[0] == set()


def test_the_code_digest_follows_the_version_and_every_source_file(tmp_path):
    from mvdhpe.pipeline import source_digest

    src = shutil.copytree(Path(mvdhpe.__file__).parent, tmp_path / "mvdhpe", ignore=shutil.ignore_patterns("*.pyc"))
    first = source_digest(src, "1.0")
    assert source_digest(src, "1.0") == first and source_digest(src, "1.1") != first
    (src / "pipeline.py").write_text((src / "pipeline.py").read_text() + "\n# an edit\n")
    edited = source_digest(src, "1.0")
    (src / "calibration" / "new_module.py").write_text("")
    added = source_digest(src, "1.0")
    assert len({first, edited, added}) == 3
    (src / "notes.txt").write_text("not source")  # other files are not code
    assert source_digest(src, "1.0") == added


def test_the_ground_truth_is_an_input_of_evaluate_only(office_small, office_run, tmp_path, capsys):
    session, out = copy(office_small, tmp_path / "s"), copy(office_run, tmp_path / "r")
    with open(session / "gt" / "calibration.toml", "a") as f:
        f.write("# edited\n")
    assert run(session, out, capsys)[0] == {"evaluate"}  # the same scores: the report stays
    shutil.rmtree(session / "gt")
    ran, printed = run(session, out, capsys)
    assert ran == {"report"} and "evaluate" not in printed and "PCP" not in printed
    assert not (out / "metrics.json").exists() and "evaluate" not in json.loads((out / "stages.json").read_text())


def keep_persons(root, persons):
    """Drop the detections of every other person from a session (and its ground truth)."""
    truth = load_labels(root / "gt" / "detection_ids.json")
    det = load_session(root).load_keypoints()
    keep = {key: np.isin(truth[key], persons) for key in det.keypoints}
    kept = Detections2D(det.skeleton, {k: v[keep[k]] for k, v in det.keypoints.items()},
                        {k: v[keep[k]] for k, v in det.boxes.items()})  # fmt: skip
    save_session_keypoints(root, kept)
    shutil.rmtree(root / "gt")


def test_a_session_with_fewer_persons_leaves_only_its_trc_files(office_small, office_run, tmp_path, capsys):
    out = copy(office_run, tmp_path / "r")
    before = trc_files(out)
    two = copy(office_small, tmp_path / "two")
    keep_persons(two, [0, 1])
    assert run(two, out, capsys)[0] == RUN_STAGES - {"evaluate"}
    ids = load_poses(out / "poses3d.npz").person_ids()
    assert trc_files(out) == sorted(f"person_{int(i)}.trc" for i in ids) and len(ids) < len(before)


def _truncate(path):
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


DAMAGE = {  # what is done to a result, and the stages that must rerun (at least)
    "deleted TRC": (lambda out: (out / "trc" / "person_1.trc").unlink(), {"export"}),
    "truncated report": (lambda out: _truncate(out / "report.html"), {"report"}),
    "truncated poses": (lambda out: _truncate(out / "poses3d.npz"), {"reconstruct"}),
    "garbage stages.json": (lambda out: (out / "stages.json").write_bytes(b"\x00{garbage"), RUN_STAGES),
}


@pytest.mark.parametrize("damage", DAMAGE)
def test_a_damaged_result_is_recomputed(office_small, office_run, damage, tmp_path, capsys):
    out = copy(office_run, tmp_path / "r")
    harm, reruns = DAMAGE[damage]
    harm(out)
    ran, _ = run(office_small, out, capsys)
    assert reruns <= ran and (damage != "deleted TRC" or ran == reruns)
    assert (out / "trc" / "person_1.trc").read_bytes() == (office_run / "trc" / "person_1.trc").read_bytes()
    assert (out / "report.html").read_text().endswith("</html>\n")
    assert_same_poses(out / "poses3d.npz", office_run / "poses3d.npz")
    assert set(json.loads((out / "stages.json").read_text())) == RUN_STAGES


HOLD = """import sys, time
from mvdhpe.io.lock import folder_lock
with folder_lock(sys.argv[1]):
    print("locked", flush=True)
    time.sleep(120)
"""


def test_a_second_run_into_a_folder_in_use_is_refused(office_small, tmp_path, capsys):
    out = tmp_path / "r"
    out.mkdir()
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(out)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        t0 = time.perf_counter()
        assert main(["run", str(office_small), "--out", str(out)]) == 2
        assert time.perf_counter() - t0 < 5  # at once, not after waiting
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and err.startswith("mvdhpe: error: ")
        assert f"PID {holder.pid}" in err and "--out" in err
        assert [p.name for p in out.iterdir()] == [LOCK_FILE]  # nothing written
    finally:
        holder.kill()  # like kill -9: the lock file stays, naming the dead holder
        holder.wait()
    assert str(holder.pid) in (out / LOCK_FILE).read_text()
    with folder_lock(out):  # ... and does not block
        pass


def test_a_run_killed_at_a_random_moment_resumes_to_the_same_poses(office_small, tmp_path):
    def command(out):
        return [sys.executable, "-m", "mvdhpe", "-q", "run", str(office_small), "--out", str(out)]

    t0 = time.perf_counter()
    subprocess.run(command(tmp_path / "whole"), check=True)
    whole = time.perf_counter() - t0
    rng, out, kills, share = random.Random(3), tmp_path / "killed", 0, 1.0
    for _ in range(8):  # two kills; a run that ends first (the machine got faster) starts over, killed earlier
        proc = subprocess.Popen(command(out))
        try:
            proc.wait(timeout=rng.uniform(0.3, 0.9) * share * whole)
            shutil.rmtree(out)
            share /= 2
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            kills += 1
        if kills == 2:
            break
    assert kills
    assert main(["-q", "run", str(office_small), "--out", str(out)]) == 0
    assert_same_poses(out / "poses3d.npz", tmp_path / "whole" / "poses3d.npz")
    assert trc_files(out) == trc_files(tmp_path / "whole") and not list(out.glob(".*.tmp"))
