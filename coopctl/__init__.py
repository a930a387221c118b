"""coopctl: constraint enforcement on a cooperative UAV-UGV manipulation system.

Reproduces and extends Nguyen, Catoire and Garone, "Control of a Quadrotor and
a Ground Vehicle Manipulating an Object".
"""

from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as _version

try:
    __version__ = _version("coopctl")
    """The installed distribution's version (its metadata): what ``coopctl --version`` prints."""
except PackageNotFoundError:  # a source tree used without installing it
    __version__ = "0.1.0+source"
