"""The demo's report: one self-contained HTML page of a scene's prediction (``report.html``)."""
