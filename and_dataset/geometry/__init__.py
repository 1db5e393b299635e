"""Geometry: SE(3) poses, camera models and undistortion maps (plain NumPy)."""
