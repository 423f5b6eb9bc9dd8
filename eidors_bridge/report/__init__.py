"""``report.html``: the HTML page of a run (``html``) and of a model folder (``folder``)."""

from eidors_bridge.report.folder import (
    RECONSTRUCTION_FIGURES,
    write_folder_report,
)
from eidors_bridge.report.html import (
    ReportFigure,
    format_value,
    render_report,
    write_report,
)

__all__ = [
    "RECONSTRUCTION_FIGURES",
    "ReportFigure",
    "format_value",
    "render_report",
    "write_folder_report",
    "write_report",
]
