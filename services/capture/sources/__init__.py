"""Capture sources: each yields :class:`~services.capture.sources.base.Frame` objects.

Modules import their heavy dependency (pyrealsense2, the simulator) only when opened.
"""
