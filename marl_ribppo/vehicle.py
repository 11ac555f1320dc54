"""Vehicle limits that every component shares (pure constants, no imports).

highway-env's kinematic vehicle clips its speed to ``MAX_SPEED``; the HDV policies, the
ego's MPC, the greedy test ego and the falsifiers' worst-case programs all use this one
value, so that no plan asks for a speed the simulator cannot reach.
"""

from __future__ import annotations

import math

MAX_SPEED = 40.0
"""Highest speed of any vehicle [m/s] (highway-env's ``Vehicle.MAX_SPEED``)."""
MAX_STEERING = math.pi / 3
"""Largest front-wheel steering angle [rad] (highway-env's ``MAX_STEERING_ANGLE``)."""
ACCEL_LIMIT = 10.0
"""Bound on any commanded acceleration [m/s^2] (replay entries, continuous actions)."""
DEFAULT_LENGTH = 5.0
"""Vehicle length [m] (highway-env's ``Vehicle.LENGTH``)."""
DEFAULT_WIDTH = 2.0
"""Vehicle width [m] (highway-env's ``Vehicle.WIDTH``)."""
