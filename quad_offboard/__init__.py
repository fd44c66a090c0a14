"""quad-offboard: multivariable MRAC (LDS output tracking) for quadrotors in offboard mode over MAVLink.

The equations cited as "eq. N" throughout are those of the paper "A multivariable adaptive controller for
a quadrotor with guaranteed matching conditions"; docs/controller.md and docs/design.md say which
equation each module implements.
"""

__version__ = "0.1.0"
