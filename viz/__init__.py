"""Visualisation of sulpes runs in meshcat (reads results; the core never needs it)."""

from .meshcat_view import (
    TORQUE_ARROW_M_PER_NM,
    ArmScene,
    LiveView,
    RecordingWindow,
    animation_html,
    close_viewer,
    export_html,
    frame_camera,
    look_at_task,
    notebook_view,
    serve,
    snapshot_html,
)

__all__ = [
    "ArmScene",
    "LiveView",
    "RecordingWindow",
    "animation_html",
    "close_viewer",
    "export_html",
    "frame_camera",
    "look_at_task",
    "notebook_view",
    "serve",
    "snapshot_html",
    "TORQUE_ARROW_M_PER_NM",
]
