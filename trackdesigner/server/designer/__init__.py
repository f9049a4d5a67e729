"""The 3D track designer (viser): ``app`` (the :class:`Designer`: server, threads, status),
``scene`` (gates, gizmos, spline, drone), ``editor`` (the planner thread), ``panel`` (the
controls), ``files`` (the Files panel) with ``transfers`` (its import/export helpers) and
``browser`` (each browser's own selection, gizmo handles and view) and ``protocol`` (viser's wire
format, for the benchmark and tests)."""

from trackdesigner.server.designer.app import DESIGNER_THREADS, Designer
from trackdesigner.server.designer.editor import DesignSnapshot, Editor
from trackdesigner.server.designer.scene import gizmo_name

__all__ = ["DESIGNER_THREADS", "DesignSnapshot", "Designer", "Editor", "gizmo_name"]
