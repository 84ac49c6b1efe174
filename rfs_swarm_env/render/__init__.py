"""Rendering: frames (pygame-ce) and video."""
