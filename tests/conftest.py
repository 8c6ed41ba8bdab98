"""Shared fixtures: keep tests off the user's home (rerun analytics) and give each a temp dir."""

import os

os.environ.setdefault("RERUN_ANALYTICS", "0")
os.environ.setdefault("MPLBACKEND", "Agg")
