"""metis-eval: the harness (environment, sensors, recording, runner, results, CLI)."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("metis-eval")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+source"
