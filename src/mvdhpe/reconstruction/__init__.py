"""3D poses from calibrated views: depth-constrained triangulation."""
