"""Visualisation of sulpes runs in meshcat (reads results; the core never needs it)."""

from viz.meshcat_view import (
    TORQUE_ARROW_M_PER_NM,
    ArmScene,
    LiveView,
    RecordingWindow,
    close_viewer,
    export_html,
    serve,
)

__all__ = ["ArmScene", "LiveView", "RecordingWindow", "close_viewer", "export_html", "serve",
           "TORQUE_ARROW_M_PER_NM"]
