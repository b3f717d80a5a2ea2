"""Camera calibration from people: keypoint correspondences -> pairwise poses -> one metric frame."""
