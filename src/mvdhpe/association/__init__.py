"""Cross-view person association: appearance and shape descriptors, constrained clustering, tracking."""
