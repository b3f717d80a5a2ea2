"""Bad input: a one-line error (exit 2) naming the file, camera or key, found before anything is
overwritten; never a traceback, a misleading message or a silently wrong result (docs/bad-input.md)."""

import json
import math
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from mvdhpe.cli import main

KP = "keypoints2d.json"


@pytest.fixture(scope="module")
def session(office_small) -> Path:
    """The tests' simulated office (read-only: ``work`` gives a copy to damage)."""
    return office_small


@pytest.fixture(scope="module")
def results(office_run) -> Path:
    """A completed ``mvdhpe run`` of that session (read-only)."""
    return office_run


@pytest.fixture
def work(session, results, tmp_path):
    """A copy of the session to damage, an output folder holding earlier results, and their contents."""
    s, out = tmp_path / "s", tmp_path / "out"
    shutil.copytree(session, s)
    shutil.copytree(results, out)
    return s, out, _contents(out)


def _contents(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _exit(argv: list[str]) -> int:
    try:
        return main(argv)
    except SystemExit as exc:  # argparse's own errors
        return exc.code


def _fails(argv, capsys, *words) -> str:
    """Runs the command: exit 2 with one error line holding every word; returns that line."""
    assert _exit(argv) == 2
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if "error:" in line]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert all(w in lines[0] for w in words), lines[0]
    return lines[0]


def _edit_toml(path: Path, old: str, new: str, count: int = 1) -> None:
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, count))


def _edit_keypoints(path: Path, edit) -> None:
    doc = json.loads(path.read_text())
    edit(doc)
    path.write_text(json.dumps(doc))


def _set_metadata(s: Path, line: str) -> None:
    _edit_toml(s / "cameras.toml", "fps = 30.0", line)


def _scale_keypoints(doc, factor: float) -> None:
    for ann in doc["annotations"]:
        ann["keypoints"] = [v * factor if i % 3 < 2 else v for i, v in enumerate(ann["keypoints"])]


def _every(doc, key: str, value) -> None:
    for item in doc["images" if key in ("camera", "frame") else "annotations"]:
        item[key] = value(item[key]) if callable(value) else value


def _depth_files(s: Path, cam: str):
    return sorted((s / cam / "depth").glob("*.png"))


# Category 1: a traceback where a one-line error belongs.
TRACEBACKS = {
    "fps a string": (lambda s: _set_metadata(s, 'fps = "thirty"'), ["cameras.toml [metadata] fps", "'thirty'"]),
    "fps a list": (lambda s: _set_metadata(s, "fps = [30]"), ["cameras.toml [metadata] fps", "[30]"]),
    "keypoints a list": (lambda s: (s / "kinect_0" / KP).write_text("[1, 2]"), ["kinect_0/keypoints2d.json"]),
    "keypoints a string": (lambda s: (s / "kinect_0" / KP).write_text('"x"'), ["kinect_0/keypoints2d.json", "str"]),
    "image without id": (
        lambda s: _edit_keypoints(s / "kinect_1" / KP, lambda d: d["images"][0].pop("id")),
        ["kinect_1/keypoints2d.json", "'id'"],
    ),
    "images an object": (
        lambda s: _edit_keypoints(s / "kinect_1" / KP, lambda d: d.update(images={"0": d["images"][0]})),
        ["kinect_1/keypoints2d.json", "'images'"],
    ),
    "null annotation": (
        lambda s: _edit_keypoints(s / "kinect_2" / KP, lambda d: d["annotations"].append(None)),
        ["kinect_2/keypoints2d.json", "'annotations'"],
    ),
    "every coordinate 1e308": (
        lambda s: _edit_keypoints(s / "kinect_3" / KP, lambda d: _scale_keypoints(d, 1e308)),
        ["kinect_3/keypoints2d.json", "1e+06 px"],
    ),
}


@pytest.mark.parametrize("case", TRACEBACKS)
def test_malformed_input_is_a_one_line_error(work, capsys, case):
    s, out, before = work
    damage, words = TRACEBACKS[case]
    damage(s)
    _fails(["run", str(s), "--out", str(out)], capsys, *words)
    assert _contents(out) == before
    if case.startswith("fps"):
        _fails(["info", str(s)], capsys, *words)


@pytest.mark.parametrize(
    "args, words",
    [
        (["--seed", "-1"], ["--seed", "'-1'"]),
        (["--config", "seed.toml"], ["seed.toml", "seed must be between 0 and"]),
    ],
)
def test_a_negative_seed_is_refused_before_any_stage(work, capsys, monkeypatch, args, words):
    s, out, before = work
    monkeypatch.chdir(s.parent)
    Path("seed.toml").write_text("seed = -1\n")
    _fails(["run", str(s), "--out", str(out), *args], capsys, *words)
    assert _contents(out) == before


def test_an_output_folder_that_is_a_file_or_the_session_is_refused(work, capsys):
    s, out, before = work
    (s.parent / "fake.mkv").write_bytes(b"x")
    _fails(["run", str(s), "--out", str(s.parent / "fake.mkv")], capsys, "fake.mkv is a file", "give a folder")
    _fails(["run", str(s), "--out", str(s)], capsys, "is the session folder")
    assert not (s / "calibration.toml").exists() and (s.parent / "fake.mkv").read_bytes() == b"x"


def test_ctrl_c_is_one_line_and_exit_130(work, capsys, monkeypatch):
    import mvdhpe.pipeline

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    s, out, before = work
    monkeypatch.setattr(mvdhpe.pipeline, "_run_stages", interrupted)
    assert _exit(["run", str(s), "--out", str(out)]) == 130
    err = capsys.readouterr().err
    assert "Traceback" not in err and "interrupted; run the same command again" in err
    assert _contents(out) == before


def test_a_garbage_npz_given_to_eval(session, tmp_path, capsys):
    (tmp_path / "poses3d.npz").write_bytes(b"PK\x03\x04 not a zip archive at all")
    _fails(["eval", str(tmp_path / "poses3d.npz"), str(session)], capsys, "poses3d.npz", "not a valid poses file")
    (tmp_path / "poses3d.npz").write_bytes(b"")
    _fails(["eval", str(tmp_path / "poses3d.npz"), str(session)], capsys, "poses3d.npz")


def test_one_absurd_coordinate_is_read_as_missing(work, capsys, caplog):
    s, out, _ = work

    def one_far(doc):
        doc["annotations"][0]["keypoints"][0] = 1e308

    _edit_keypoints(s / "kinect_0" / KP, one_far)
    assert main(["run", str(s), "--out", str(out)]) == 0  # crashed in the report stage before
    assert (out / "report.html").is_file()
    assert "kinect_0/keypoints2d.json" in caplog.text and "read as missing" in caplog.text


# Category 2: messages that blamed the camera layout ("share no view of any person") for another cause.
def _rename_camera(s: Path) -> None:
    (s / "kinect_0").rename(s / "front")
    for f in (s / "cameras.toml", s / "gt" / "calibration.toml"):
        _edit_toml(f, '"kinect_0"', '"front"')


MISLEADING = {
    "keypoints of an unknown camera": (
        lambda s: _edit_keypoints(s / "kinect_0" / KP, lambda d: _every(d, "camera", "kinect_9")),
        ["kinect_0/keypoints2d.json", "['kinect_9']", "'kinect_0'", '"camera"'],
    ),
    "keypoints of other frames": (
        lambda s: _edit_keypoints(s / "kinect_1" / KP, lambda d: _every(d, "frame", lambda f: f + 1000)),
        ["kinect_1/keypoints2d.json", "are not in the session", "(1000..", "frames 0..", '"frame"'],
    ),
    "renamed camera folder": (_rename_camera, ["front/keypoints2d.json", "['kinect_0']", "'front'"]),
    "one camera without keypoints": (
        lambda s: (s / "kinect_2" / KP).unlink(),
        ["kinect_2/keypoints2d.json missing", "--write-session"],
    ),
    "NaN focal length": (
        lambda s: _edit_toml(s / "cameras.toml", "151.25", "nan"),
        ["cameras.toml [cam_0] (camera 'kinect_0')", "finite"],
    ),
    "infinite focal length": (
        lambda s: _edit_toml(s / "cameras.toml", "151.25", "inf", 2),
        ["cameras.toml [cam_0] (camera 'kinect_0')", "finite"],
    ),
    "all keypoint scores NaN": (
        lambda s: _edit_keypoints(s / "kinect_3" / KP, lambda d: _every(d, "keypoint_scores", [math.nan] * 17)),
        ["kinect_3/keypoints2d.json", "every keypoint score is NaN"],
    ),
    "blank colour images": (lambda s: _blank_colour(s, "kinect_2"), ["kinect_2/color", "'kinect_2'", "blank"]),
}


def _blank_colour(s: Path, camera: str) -> None:
    for f in sorted((s / camera / "color").iterdir()):
        cv2.imwrite(str(f), np.zeros_like(cv2.imread(str(f))))


@pytest.mark.parametrize("case", MISLEADING)
def test_the_real_cause_is_named(work, capsys, case):
    s, out, before = work
    damage, words = MISLEADING[case]
    damage(s)
    line = _fails(["run", str(s), "--out", str(out)], capsys, *words)
    assert "share no view" not in line and "sync=" not in line and "overwrite=" not in line
    assert _contents(out) == before


# Category 3: results that were silently wrong (exit 0).
def _zero_depth(s: Path) -> None:
    for f in _depth_files(s, "kinect_1"):
        cv2.imwrite(str(f), np.zeros_like(cv2.imread(str(f), cv2.IMREAD_UNCHANGED)))


def _depth_in_metres(s: Path) -> None:
    for f in _depth_files(s, "kinect_2"):
        cv2.imwrite(str(f), (cv2.imread(str(f), cv2.IMREAD_UNCHANGED) // 1000).astype(np.uint16))


def _float_depth(s: Path) -> None:
    for f in _depth_files(s, "kinect_2"):
        metres = cv2.imread(str(f), cv2.IMREAD_UNCHANGED).astype(np.float32) / 1000
        ok, buf = cv2.imencode(".tiff", metres)
        f.write_bytes(buf.tobytes())


def _config(s: Path, text: str) -> list[str]:
    (s.parent / "mvdhpe.toml").write_text(text)
    return ["--config", str(s.parent / "mvdhpe.toml")]


NONSENSE = {
    "keypoints of a 4x larger image": (
        lambda s: _edit_keypoints(s / "kinect_0" / KP, lambda d: _scale_keypoints(d, 4)),
        ["kinect_0/keypoints2d.json", "outside the 320x180 image", "'kinect_0'"],
    ),
    "depth all zero": (_zero_depth, ["kinect_1/depth", "'kinect_1'", "0 everywhere"]),
    "depth in metres": (_depth_in_metres, ["kinect_2/depth", "'kinect_2'", "metres"]),
    "float depth": (_float_depth, ["kinect_2/depth/000000.png", "float32", "metres x 1000"]),
    "fps nan": (lambda s: _set_metadata(s, "fps = nan"), ["cameras.toml [metadata] fps", "nan"]),
    "synchronised misspelt": (  # read as one clock, the cameras came out 12 degrees off with every check ok
        lambda s: _set_metadata(s, "fps = 30.0\nsynchronized = false"),
        ["cameras.toml", "unknown key 'synchronized' in [metadata]", "did you mean 'synchronised'?"],
    ),
    "tolerance_scale tiny": (
        lambda s: _config(s, "[calibrate]\ntolerance_scale = 1e-9\n"),
        ["mvdhpe.toml", "[calibrate] tolerance_scale", "1e-09"],
    ),
    "tolerance_scale inf": (
        lambda s: _config(s, "[calibrate]\ntolerance_scale = inf\n"),
        ["mvdhpe.toml", "[calibrate] tolerance_scale", "finite"],
    ),
}


@pytest.mark.parametrize("case", NONSENSE)
def test_probably_wrong_results_are_refused(work, capsys, case):
    s, out, before = work
    damage, words = NONSENSE[case]
    extra = damage(s) or []
    _fails(["run", str(s), "--out", str(out), *extra], capsys, *words)
    assert _contents(out) == before


@pytest.mark.parametrize(
    "text, words",
    [
        ("[detect]\ninput_size = [500]\n", ["[detect] input_size", "multiples of 32", "[500]"]),
        ("[detect]\ninput_size = [0]\n", ["[detect] input_size", "[0]"]),
        ("[detect]\nkeypoint_threshold = -0.5\n", ["[detect] keypoint_threshold", "between 0 and 1"]),
        ("[detect]\nperson_threshold = 1.5\n", ["[detect] person_threshold", "-1 or between 0 and 1"]),
        ("[export]\nfps = nan\n", ["[export] fps", "finite"]),
    ],
)
def test_config_check_refuses_out_of_range_values(tmp_path, capsys, text, words):
    (tmp_path / "mvdhpe.toml").write_text(text)
    _fails(["config", "--check", str(tmp_path / "mvdhpe.toml")], capsys, "mvdhpe.toml", *words)


def test_eval_needs_two_shared_cameras_and_says_how_many_it_compared(session, results, tmp_path, capsys):
    text = (results / "calibration.toml").read_text()
    one, two = tmp_path / "one.toml", tmp_path / "two.toml"
    one.write_text(text[: text.index("[cam_1]")] + text[text.index("[metadata]") :])
    two.write_text(text[: text.index("[cam_2]")] + text[text.index("[metadata]") :])
    _fails(["eval", str(one), str(session)], capsys, "two or more cameras", "1 compared")
    assert main(["eval", str(two), str(session)]) == 0
    assert "camera.count                           2" in capsys.readouterr().out
    assert main(["eval", str(two), str(session), "--json"]) == 0
    out = json.loads(capsys.readouterr().out, parse_constant=lambda c: pytest.fail(f"{c} in JSON output"))
    assert out["camera.count"] == 2 and out["camera.similarity.scale"] is None  # NaN (needs 3 cameras) -> null


def test_results_are_strict_json(results):
    from mvdhpe.io.atomic import dumps_json

    assert json.loads(dumps_json({"a": [math.nan, np.float32(1.5), np.inf], "b": np.arange(2)})) == {
        "a": [None, 1.5, None],
        "b": [0, 1],
    }
    for name in ("metrics.json", "calibration_report.json"):
        json.loads((results / name).read_text(), parse_constant=lambda c, name=name: pytest.fail(f"{c} in {name}"))


# Category 4: errors that came only after earlier stages had written their results.
LATE = {
    "fps 0": (lambda s: _set_metadata(s, "fps = 0"), ["cameras.toml [metadata] fps", "positive"]),
    "negative export fps": (lambda s: _config(s, "[export]\nfps = -30\n"), ["mvdhpe.toml", "[export] fps", "-30"]),
    "negative tolerance_scale": (
        lambda s: _config(s, "[calibrate]\ntolerance_scale = -1\n"),
        ["mvdhpe.toml", "[calibrate] tolerance_scale", "-1"],
    ),
}


@pytest.mark.parametrize("case", LATE)
def test_bad_settings_fail_before_the_first_stage(work, capsys, case):
    s, out, before = work
    damage, words = LATE[case]
    extra = damage(s) or []
    _fails(["run", str(s), "--out", str(out), "--from", "associate", *extra], capsys, *words)
    assert _contents(out) == before  # --from forces every stage: none of them started


# Property: every reader, given any bytes or any JSON / TOML structure (mostly near a valid file),
# returns a result or raises the project's own MvdhpeError, never another exception.
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

PROPERTY = settings(max_examples=60, derandomize=True, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])  # fmt: skip
SCALARS = st.one_of(st.booleans(), st.integers(-(2**63), 2**63 - 1), st.floats(), st.text(max_size=8))
TOML_VALUES = st.recursive(SCALARS, lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=6), c,
                           max_size=4), max_leaves=12)  # fmt: skip
JSON_VALUES = st.recursive(SCALARS | st.none(), lambda c: st.lists(c, max_size=4) | st.dictionaries(
                           st.text(max_size=6), c, max_size=4), max_leaves=12)  # fmt: skip


def near(template, values):
    """``template`` with any part dropped or replaced by one of ``values`` (each part kept most often)."""
    if isinstance(template, dict):
        parts = {k: near(v, values) for k, v in template.items()}
        kept = st.fixed_dictionaries(parts) | st.fixed_dictionaries({}, optional=parts)
    elif isinstance(template, list) and template:
        kept = st.tuples(*(near(v, values) for v in template)).map(list) | st.lists(
            near(template[0], values), max_size=3
        )
    else:
        kept = st.just(template)
    return st.one_of(kept, kept, kept, kept, kept, values)


def _reads_or_refuses(read, path: Path, data: bytes) -> None:
    from mvdhpe.errors import MvdhpeError

    path.write_bytes(data)
    try:
        read(path)
    except MvdhpeError:
        pass


def _toml_bytes(doc) -> bytes:
    import tomli_w

    return tomli_w.dumps(doc if isinstance(doc, dict) else {"value": doc}).encode()


def _json_bytes(doc) -> bytes:
    return json.dumps(doc).encode()


def _cameras_template(with_pose: bool) -> dict:
    from mvdhpe.io.calibration import camera_table
    from mvdhpe.synth.procedural import ring_rig

    cam = ring_rig(1, rng=np.random.default_rng(0))[0]
    return {"cam_0": camera_table(cam, with_pose), "metadata": {"fps": 30.0, "error": 0.0}}


def _coco_template() -> dict:
    image = {"id": 0, "file_name": "c/000000.jpg", "camera": "c", "frame": 0}
    ann = {"id": 0, "image_id": 0, "keypoints": [10.0, 20.0, 2] * 17, "keypoint_scores": [0.9] * 17,
           "bbox": [1.0, 2.0, 30.0, 40.0], "score": 0.8}  # fmt: skip
    return {"images": [image], "annotations": [ann]}


def _config_template() -> dict:
    from mvdhpe.config import default_config_text, tomllib

    return tomllib.loads(default_config_text())


def _load_session_folder(path: Path) -> None:
    from mvdhpe.io.session import load_session

    load_session(path.parent)


def _load_openpose(path: Path) -> None:
    from mvdhpe.io.keypoints2d import load_openpose_folder

    load_openpose_folder(path.parent, "c")


def _readers():
    from mvdhpe.config import load_config
    from mvdhpe.io.calibration import load_calibration
    from mvdhpe.io.keypoints2d import load_coco_keypoints
    from mvdhpe.io.labels import load_labels
    from mvdhpe.poses import load_poses

    person = {"id": 0, "joints": [[0.0, 1.0, 2.0]] * 17, "confidence": [0.5] * 17, "views": [2] * 17}
    return {  # name: (file name, reader, template, structure -> bytes, values)
        "cameras.toml": ("cameras.toml", _load_session_folder, _cameras_template(False), _toml_bytes, TOML_VALUES),
        "calibration": ("calibration.toml", load_calibration, _cameras_template(True), _toml_bytes, TOML_VALUES),
        "coco": ("keypoints2d.json", load_coco_keypoints, _coco_template(), _json_bytes, JSON_VALUES),
        "openpose": ("x_000000000000_keypoints.json", _load_openpose,
                     {"people": [{"pose_keypoints_2d": [1.0, 2.0, 0.5] * 25}]}, _json_bytes, JSON_VALUES),
        "poses jsonl": ("poses3d.jsonl", load_poses, {"frame": 0, "skeleton": "coco17", "persons": [person]},
                        _json_bytes, JSON_VALUES),
        "labels": ("labels.json", load_labels, {"c": {"0": [0, -1]}}, _json_bytes, JSON_VALUES),
        "mvdhpe.toml": ("mvdhpe.toml", load_config, _config_template(), _toml_bytes, TOML_VALUES),
    }  # fmt: skip


READERS = _readers()


@pytest.mark.parametrize("name", READERS)
def test_any_bytes_are_read_or_refused(tmp_path, name):
    file_name, read, *_ = READERS[name]

    @PROPERTY
    @given(st.binary(max_size=400))
    def check(data):
        _reads_or_refuses(read, tmp_path / file_name, data)

    check()


@pytest.mark.parametrize("name", READERS)
def test_any_structure_is_read_or_refused(tmp_path, name):
    file_name, read, template, to_bytes, values = READERS[name]

    @PROPERTY
    @given(near(template, values))
    def check(doc):
        _reads_or_refuses(read, tmp_path / file_name, to_bytes(doc))

    check()


ARRAYS = st.one_of(
    st.integers(-5, 5).map(np.array),
    st.lists(st.floats(), max_size=6).map(np.array),
    st.lists(st.lists(st.integers(-3, 3), min_size=2, max_size=2), max_size=3).map(np.array),
    st.text(max_size=8).map(np.array),
    st.just(np.full((1, 1, 17, 3), np.nan)),
)


@given(st.fixed_dictionaries({}, optional={k: ARRAYS for k in ("frames", "ids", "joints", "skeleton", "confidence",
                                                                 "views")}))  # fmt: skip
@PROPERTY
def test_any_npz_arrays_are_read_or_refused(tmp_path, arrays):
    import io

    from mvdhpe.poses import load_poses

    buf = io.BytesIO()
    np.savez(buf, **arrays)
    _reads_or_refuses(load_poses, tmp_path / "poses3d.npz", buf.getvalue())


@PROPERTY
@given(st.binary(max_size=400))
def test_any_npz_bytes_are_read_or_refused(tmp_path, data):
    from mvdhpe.poses import load_poses

    _reads_or_refuses(load_poses, tmp_path / "poses3d.npz", data)
