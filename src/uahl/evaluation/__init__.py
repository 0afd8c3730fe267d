"""Evaluation: metrics (Tables 1-2), uncertainty quality, reports."""
