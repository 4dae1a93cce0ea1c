"""Altitude hold: the vertical part of every setpoint our laws fly, the transit altitude held.

One rule for the ground station's hold setpoints (:func:`~.setpoints.hold_setpoint`) and each
period's setpoints (:class:`~.setpoints.Outputs`), of the ground station and of the agent.
``e``: the altitude error, the transit altitude minus the measured height (m, up); works on
floats and numpy arrays alike.
"""

from __future__ import annotations

from typing import Any

K_ALT_V = 1.0  # 1/s, altitude hold gain of velocity setpoints
K_ALT_P, K_ALT_D = 4.0, 4.0  # 1/s^2, 1/s: altitude hold of acceleration setpoints


def climb_velocity(e: Any) -> Any:
    """The velocity up (m/s) of a velocity setpoint: ``K_ALT_V e``."""
    return K_ALT_V * e


def climb_acceleration(e: Any, v_up: Any) -> Any:
    """The acceleration up (m/s^2) of an acceleration setpoint: ``K_ALT_P e - K_ALT_D v_up``."""
    return K_ALT_P * e - K_ALT_D * v_up
