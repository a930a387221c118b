"""coopctl: constraint enforcement on a cooperative UAV-UGV manipulation system.

Reproduces and extends Nguyen, Catoire and Garone, "Control of a Quadrotor and
a Ground Vehicle Manipulating an Object".
"""

__version__ = "0.1.0"
