"""quad-offboard: multivariable MRAC (LDS output tracking) for quadrotors in offboard mode over MAVLink.

The equations cited as "eq. N" throughout are those of the paper in
``../shared/paper/mrac-quadrotor-paper.txt`` ("A multivariable adaptive controller for a quadrotor
with guaranteed matching conditions").
"""

__version__ = "0.1.0"
