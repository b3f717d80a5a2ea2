"""mvdhpe: multi-person 3D human poses from several uncalibrated RGBD cameras."""

__version__ = "0.1.0"

from .association.session import associate  # noqa: E402
from .calibration.calibrate import CalibrationConfig, calibrate  # noqa: E402
from .camera import Camera, Intrinsics, Pose  # noqa: E402
from .detection.run import detect_path  # noqa: E402
from .errors import CalibrationError, DataError, InputError, MvdhpeError  # noqa: E402
from .evaluation import evaluate_cameras, evaluate_poses  # noqa: E402
from .io.calibration import load_calibration, save_calibration  # noqa: E402
from .io.keypoints2d import Detections2D  # noqa: E402
from .io.session import Session, SessionWriter, load_session  # noqa: E402
from .pipeline import run  # noqa: E402
from .poses import Poses3D, load_poses, save_poses  # noqa: E402
from .reconstruction.session import reconstruct  # noqa: E402
from .triangulation import triangulate  # noqa: E402

__all__ = [
    "CalibrationConfig", "CalibrationError", "Camera", "DataError", "Detections2D", "InputError", "Intrinsics",
    "MvdhpeError", "Pose", "Poses3D", "Session", "SessionWriter", "associate", "calibrate", "detect_path",
    "evaluate_cameras", "evaluate_poses", "load_calibration", "load_poses", "load_session", "reconstruct", "run",
    "save_calibration", "save_poses", "triangulate",
]  # fmt: skip
