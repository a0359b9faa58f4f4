"""Evaluation: metrics against truth, HTML report, rerun visualisation. Reads files only."""
