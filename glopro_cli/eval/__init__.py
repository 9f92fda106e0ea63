"""Evaluation: metrics as pure functions of arrays and masks (metrics.py), the runner that wires
sequences to the tracker and the metrics, and the reports (CSV, Markdown, plots)."""
