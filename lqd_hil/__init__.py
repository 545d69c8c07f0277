"""lqd-hil: vision-based LQD dual-control docking for rovers."""

from importlib.metadata import PackageNotFoundError, version

try:
    # The one source of the version is pyproject.toml; installed (also editable), it is here.
    __version__ = version("lqd-hil")
except PackageNotFoundError:  # a source tree on PYTHONPATH that was never installed
    __version__ = "0+unknown"
