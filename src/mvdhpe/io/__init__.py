"""File formats: session folders, calibration TOML, 2D keypoints, and real-dataset readers."""
