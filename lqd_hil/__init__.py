"""lqd-hil: vision-based LQD dual-control docking for rovers."""

__version__ = "0.1.0"
