"""What the robot draws from its battery: P(v, ω) = P_IDLE + K_V·|v| + K_OMEGA·|ω|, in watts.

A linear model of a Pioneer P3-DX class robot carrying a 2D lidar and an on-board computer. It is
deliberately simple: the allocator's planning energy model has the same form (per metre, per
radian, per second), so the planner can be fitted to what the PyBaMM battery really drew. All
constants live here, each with the reason for its value.
"""

from __future__ import annotations

from base.platform import OMEGA_MAX, V_MAX

#: W. Electronics that run whether or not the robot moves: a small PC (NUC or Jetson class) at
#: about 15 W, a 2D lidar at about 8 W, the P3-DX microcontroller, motor drivers and encoders at
#: about 5 W, and the radio. For small indoor robots this idle draw is the largest term.
P_IDLE = 30.0
#: W per m/s of forward speed. Rolling resistance of a 15–20 kg robot with payload on an indoor
#: floor (C_rr ≈ 0.03) is about 6 N, so 6 W at 1 m/s at the wheels; through gearmotors and drivers
#: that are only 30–40 % efficient at these light loads, plus gearbox friction that grows with
#: motor speed, this becomes about 20 W per m/s at the battery.
K_V = 20.0
#: W per rad/s of turning. Turning in place, each wheel rolls ω·b/2 ≈ 0.165 m per radian
#: (track b ≈ 0.33 m) in opposite directions, about 3.3 W per rad/s at K_V; tyre and rear-caster
#: scrub make a turn cost more than rolling the same wheel distance, so about 2.4 times that.
K_OMEGA = 8.0

#: The nominal operating point, which sizes the battery to the paper's 15-minute robot: half the
#: top speed with a gentle turn on average (a mission mixes straight runs, turns and stops).
V_NOMINAL = 0.5 * V_MAX
OMEGA_NOMINAL = 0.25 * OMEGA_MAX


def power(v: float, omega: float) -> float:
    """Electrical power in W drawn from the pack while moving at `v` (m/s) and `omega` (rad/s)."""
    return P_IDLE + K_V * abs(v) + K_OMEGA * abs(omega)


def nominal_power() -> float:
    """The draw at the nominal operating point (37 W with the constants above)."""
    return power(V_NOMINAL, OMEGA_NOMINAL)
