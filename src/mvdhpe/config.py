"""``mvdhpe.toml``: the settings of ``mvdhpe run``, one table per stage.

Every key has a default (``mvdhpe config --print-defaults`` writes them all, commented); a
file needs only the keys it changes. Unknown tables or keys, and values of the wrong type,
outside their choices or outside their range, are errors that name the key; they are found when
a file is read or a settings object constructed, before any stage runs.
"""

from __future__ import annotations

import difflib
import math
from dataclasses import MISSING, asdict, dataclass, field, fields
from pathlib import Path

from .errors import DataError, InputError

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib


@dataclass(frozen=True)
class DetectSettings:
    """``[detect]``: 2D detection, run only when the session has no ``keypoints2d.json``."""

    backend: str = "movenet"  # movenet | yolo
    input_size: list[int] = field(default_factory=list)  # network input sizes; [] = the back-end's default
    person_threshold: float = -1.0  # minimum person score; -1 = the back-end's default
    keypoint_threshold: float = 0.1  # joints scoring lower are dropped
    refine: bool = False  # top-down second pass on each person's crop (MoveNet)
    model: str = ""  # model file (MoveNet .tflite, YOLO .onnx); "" = the installed one
    feet: bool = False  # heels and big toes from BlazePose on each person's crop: HALPE_26 detections
    feet_model: str = ""  # with feet: BlazePose pose_landmark_full.tflite; "" = the one in the installed mediapipe

    def __post_init__(self) -> None:
        _validate("detect", self)


@dataclass(frozen=True)
class SynchroniseSettings:
    """``[synchronise]``: time offsets of cameras without a sync cable (``synchronised = false`` sessions)."""

    max_offset_s: float = 2.0  # the largest offset searched for, seconds either way
    window_frames: int = 240  # consecutive frames the offsets are measured on (the busiest stretch)
    interpolate: bool = True  # keypoints and depth at a fractional offset's true instant (false: nearest frame)
    drift: bool = True  # recordings of 3 windows or more: offsets measured in a second window too (clock drift)

    def __post_init__(self) -> None:
        _validate("synchronise", self)


@dataclass(frozen=True)
class AssociateSettings:
    """``[associate]``: cross-view matching by appearance before the cameras are known."""

    method: str = "auto"  # auto (3d with depth, rgb without) | 3d | rgb | embedding | 3d+embedding (MobileNetV2)
    sample_frames: int = 150  # it feeds calibration only: at most this many frame-sets, spread over time; 0 = all

    def __post_init__(self) -> None:
        _validate("associate", self)


@dataclass(frozen=True)
class CalibrateSettings:
    """``[calibrate]``: camera poses from the people."""

    method: str = "auto"  # auto (ours with depth, rgb without) | ours | paper | rgb
    tolerance_scale: float = 0.0  # pixel thresholds x this; 0 = auto (1, or a real detector's when detected)
    icp: bool = True  # scene ICP refinement (depth only; kept when it passes its checks)
    floor: bool = True  # floor-aligned world, z up (depth only)
    reassociate: str = "auto"  # second round with geometric labels: auto (for real detections) | yes | no
    feet: bool = False  # detections with feet (HALPE_26, BODY_25...): bundle-adjust their toes and heels too
    accept_doubtful: bool = False  # go on with a calibration whose self-checks are doubtful (never failed)
    stature_m: float = 0.0  # people's height (m), the metric scale without depth; 0: the session's stature_m, else 1.70
    baseline: str = ""  # "CAM_A CAM_B METRES": distance of two camera centres, for the scale without depth
    file: str = ""  # a calibration file (ours, Pose2Sim's Calib.toml, aniposelib's) used instead of calibrating

    def __post_init__(self) -> None:
        _validate("calibrate", self)


@dataclass(frozen=True)
class ReconstructSettings:
    """``[reconstruct]``: 3D poses."""

    mode: str = "selected"  # selected | all_depth | naive
    smoothing: str = "none"  # none | savgol (offline, no lag) | one_euro (causal, under a frame of lag)
    fix_swaps: bool = True  # mirror back 2D detections whose left and right are swapped
    pictorial: bool = False  # choose body joints among the candidates by a pictorial-structure score
    fill_gaps: int = 0  # frames: joints missing this long between two frames that place them are interpolated
    track_gap: int = 0  # frames: joints one view sees take the depth of their track between frames this far apart
    track_causal: bool = False  # ... from the last frame (at most track_gap back) that placed them: earlier frames only
    skeleton_fit: bool = False  # each person's joints solved together over the frames (with track_causal: frame by
    # frame from the frames before); helps 2-3 cameras

    def __post_init__(self) -> None:
        _validate("reconstruct", self)


@dataclass(frozen=True)
class ExportSettings:
    """``[export]``: files for other tools."""

    trc: bool = True  # one OpenSim TRC file per person
    fps: float = 0.0  # frame rate written into TRC files; 0 = the session's

    def __post_init__(self) -> None:
        _validate("export", self)


@dataclass(frozen=True)
class RunConfig:
    """Settings of every stage, the seed of every random choice, and the worker processes for
    detection and the appearance description (0: every core; the results do not depend on them,
    so they are no part of any stage's digest; 1: this process, whose numerical libraries already
    use several cores)."""

    seed: int = 0
    workers: int = 0  # worker processes; 0 = every core
    detect: DetectSettings = field(default_factory=DetectSettings)
    synchronise: SynchroniseSettings = field(default_factory=SynchroniseSettings)
    associate: AssociateSettings = field(default_factory=AssociateSettings)
    calibrate: CalibrateSettings = field(default_factory=CalibrateSettings)
    reconstruct: ReconstructSettings = field(default_factory=ReconstructSettings)
    export: ExportSettings = field(default_factory=ExportSettings)

    def __post_init__(self) -> None:
        check_setting("seed", _value("seed", 0, self.seed), "", "seed")
        check_setting("workers", _value("workers", 1, self.workers), "", "workers")
        for f in fields(self):
            if f.name not in ("seed", "workers") and not isinstance(getattr(self, f.name), f.default_factory):
                raise InputError(f"{f.name} must be a {f.default_factory.__name__}, got {getattr(self, f.name)!r}")

    def stage_settings(self, stage: str) -> dict:
        """What a stage's result depends on besides its inputs (part of its digest)."""
        section = getattr(self, stage, None)
        return {"seed": self.seed, **(asdict(section) if section is not None else {})}


CHOICES = {
    ("detect", "backend"): ("movenet", "yolo"),
    ("associate", "method"): ("auto", "3d", "rgb", "embedding", "3d+embedding"),
    ("calibrate", "method"): ("auto", "ours", "paper", "rgb"),
    ("calibrate", "reassociate"): ("auto", "yes", "no"),
    ("reconstruct", "mode"): ("selected", "all_depth", "naive"),
    ("reconstruct", "smoothing"): ("none", "savgol", "one_euro"),
}
SECTIONS = {f.name: f.type for f in fields(RunConfig) if f.name not in ("seed", "workers")}
_SECTION_CLASSES = {f.name: f.default_factory for f in fields(RunConfig) if f.name in SECTIONS}


def _between(lo: float, hi: float, *special: float):
    """Rule: ``lo <= value <= hi``, or one of the ``special`` values."""

    def rule(where: str, value) -> None:
        if value not in special and not lo <= value <= hi:
            allowed = " or ".join([*(str(v) for v in special), f"between {lo} and {hi}"])
            raise InputError(f"{where} must be {allowed}, got {value!r}")

    return rule


def _input_sizes(where: str, value: list[int]) -> None:
    bad = [v for v in value if v < 32 or v > 4096 or v % 32]
    if bad:
        raise InputError(f"{where} must be multiples of 32 between 32 and 4096 (e.g. [512]), got {value}")


def parse_baseline(where: str, value: str) -> tuple[str, str, float] | None:
    """A baseline setting "CAM_A CAM_B METRES" (None for ""); InputError naming ``where``."""
    if not value.strip():
        return None
    parts = value.split()
    try:
        metres = float(parts[2]) if len(parts) == 3 else math.nan
    except ValueError:
        metres = math.nan
    if not (math.isfinite(metres) and metres > 0) or parts[0] == parts[1]:
        raise InputError(f"{where} must be two camera names and their distance in metres "
                         f"(e.g. 'kinect_0 kinect_1 2.5'), got {value!r}")  # fmt: skip
    return parts[0], parts[1], metres


def scale_settings(c: CalibrateSettings) -> dict:
    """The ``CalibrationConfig`` fields of the scale without depth: ``stature_m`` and ``baseline`` when set."""
    out: dict = {"baseline": parse_baseline("[calibrate] baseline", c.baseline)}
    if c.stature_m:
        out["stature_m"] = c.stature_m
    return out


def _frame_rate(where: str, value: float) -> None:
    from .io.session_checks import check_fps

    if value < 0:
        raise InputError(f"{where} must be 0 (the session's) or a positive frame rate, got {value}")
    if value != 0:
        check_fps(value, where, InputError)  # warns when implausibly high


#: Allowed values of each numeric key.
RULES = {
    ("", "seed"): _between(0, 2**32 - 1),
    ("", "workers"): _between(0, 1024),
    ("detect", "input_size"): _input_sizes,
    ("detect", "person_threshold"): _between(0, 1, -1),
    ("detect", "keypoint_threshold"): _between(0, 1),
    ("associate", "sample_frames"): _between(0, 10**9),
    ("synchronise", "max_offset_s"): _between(0.1, 60),
    ("synchronise", "window_frames"): _between(30, 10**6),
    ("reconstruct", "fill_gaps"): _between(0, 1000),
    ("reconstruct", "track_gap"): _between(0, 1000),
    ("calibrate", "tolerance_scale"): _between(0.1, 100, 0),
    ("calibrate", "stature_m"): _between(0.5, 2.5, 0),
    ("calibrate", "baseline"): parse_baseline,
    ("export", "fps"): _frame_rate,
}


def check_setting(where: str, value, section: str, key: str) -> None:
    """Choices, finiteness and range of one setting (``section`` "" for the seed); InputError naming ``where``."""
    choices = CHOICES.get((section, key))
    if choices and value not in choices:
        raise InputError(f"{where} must be one of {', '.join(choices)}, got {value!r}")
    if isinstance(value, float) and not math.isfinite(value):
        raise InputError(f"{where} must be a finite number, got {value}")
    rule = RULES.get((section, key))
    if rule is not None:
        rule(where, value)


def _validate(section: str, settings) -> None:
    """Type, choices and range of every field of a frozen settings object (ints given for floats become floats)."""
    for f in fields(settings):
        default = f.default if f.default is not MISSING else f.default_factory()
        where = f"[{section}] {f.name}"
        value = _value(where, default, getattr(settings, f.name))
        check_setting(where, value, section, f.name)
        object.__setattr__(settings, f.name, value)


def _value(where: str, default, value):
    """``value`` checked against the type of ``default``."""
    if isinstance(default, bool):
        ok = isinstance(value, bool)
    elif isinstance(default, float):
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        value = float(value) if ok else value
    elif isinstance(default, int):
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif isinstance(default, list):
        ok = isinstance(value, list) and all(isinstance(v, int) and not isinstance(v, bool) for v in value)
    else:
        ok = isinstance(value, str)
    if not ok:
        raise InputError(f"{where} must be {type(default).__name__}, got {value!r}")
    return value


def _section(name: str, table: dict):
    cls = _SECTION_CLASSES[name]
    known = {f.name for f in fields(cls)}
    out = {}
    for key, value in table.items():
        if key not in known:
            raise InputError(f"unknown key [{name}] {key}; keys are {', '.join(sorted(known))}")
        out[key] = value
    return cls(**out)


def parse_config(doc: dict) -> RunConfig:
    """A :class:`RunConfig` from a parsed TOML document (missing keys keep their defaults)."""
    sections = {}
    for name, table in doc.items():
        if name in ("seed", "workers"):
            continue
        if name not in SECTIONS:
            what = f"table [{name}]" if isinstance(table, dict) else f"key {name!r}"
            near = difflib.get_close_matches(name, [*SECTIONS, "seed", "workers"], n=1, cutoff=0.6)
            hint = f"did you mean {near[0]!r}? " if near else ""
            raise InputError(f"unknown {what}; {hint}tables are {', '.join(SECTIONS)} (and the keys seed, workers)")
        if not isinstance(table, dict):
            raise InputError(f"[{name}] must be a table")
        sections[name] = _section(name, table)
    return RunConfig(seed=doc.get("seed", 0), workers=doc.get("workers", RunConfig().workers), **sections)


def load_config(path: str | Path) -> RunConfig:
    """Read ``mvdhpe.toml``; errors name the file and the key."""
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DataError(f"config file not found: {path}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"{path} is not valid TOML: {exc}") from None
    try:
        return parse_config(doc)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    return str(v)


def default_config_text() -> str:
    """The full default ``mvdhpe.toml``, each key with its comment."""
    import inspect

    lines = [
        "# mvdhpe run settings; every key shown with its default.",
        f"seed = {RunConfig().seed}",
        f"workers = {RunConfig().workers}  # worker processes for the per-frame work (detection, description, "
        "reassociate, reconstruct); 0 = every core",
        "",
    ]
    for name, cls in _SECTION_CLASSES.items():
        lines.append(f"[{name}]  # {inspect.getdoc(cls).split(': ', 1)[1].replace('``', '')}")
        comments = _field_comments(cls)
        for f in fields(cls):
            value = _toml_value(getattr(cls(), f.name))
            lines.append(f"{f.name} = {value}" + (f"  # {comments[f.name]}" if f.name in comments else ""))
        lines.append("")
    return "\n".join(lines)


def _field_comments(cls) -> dict[str, str]:
    """The ``# ...`` comment after each field in the class source."""
    import inspect

    out = {}
    for line in inspect.getsource(cls).splitlines():
        name, _, rest = line.strip().partition(":")
        if "#" in rest and name.isidentifier():
            out[name] = rest.split("#", 1)[1].strip()
    return out
