"""Frames, CSV/npz and renders (pyvista lazily): imported by cli, tools and scenes, never by the engine."""
