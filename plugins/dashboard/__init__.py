"""The explanation dashboard: a live web page of what the robot sees, thinks and does.

Plugins add panels with :class:`Panel` through the ``robot_runtime_dashboard_panels`` hook (see :mod:`.panels`).
"""

from .panels import Panel, PanelError, collect_panels

__all__ = ["Panel", "PanelError", "collect_panels"]
