"""Unified Voxel Grid (issue 2)."""
