"""HTML reports: one per subject (subject.py) and the batch summary over every subject (summary.py)."""
