"""clue-ai: a benchmark suite for multimodal anomaly identification in robot manipulation."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("clue-ai")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"
