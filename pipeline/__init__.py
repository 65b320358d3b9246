"""vgrav processing stages and the command-line interface."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("vgrav")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0+unknown"

__all__ = ["__version__"]
