"""Parameters of the quadcopter and of its control cascade (frozen, documented, validated)."""

from __future__ import annotations

from dataclasses import dataclass

from ..._validation import real_in_range


def _require_positive(instance, names) -> None:
    """ValueError naming the first attribute of ``instance`` among ``names`` that is not > 0."""
    for name in names:
        real_in_range(name, getattr(instance, name), low=0.0, low_open=True)


@dataclass(frozen=True)
class QuadcopterParameters:
    """A ~1 kg quadcopter in "+" configuration (rotor 1 front, 2 left, 3 back, 4 right).

    Defaults follow a common 1 kg research quadrotor: mass 1.023 kg, inertia
    diag(0.0095, 0.0095, 0.0186) kg m^2, arm 0.222 m. The quadratic drag coefficient makes
    straight flight at 10 m/s need about 4 degrees of pitch.

    Attributes
    ----------
    mass : float [kg]
    inertia_xx, inertia_yy, inertia_zz : float [kg m^2]
    arm : float [m]
        Distance from the centre to each rotor.
    yaw_moment : float [m]
        Reaction torque about z per newton of rotor thrust (rotors 1, 3 vs 2, 4).
    motor_time_constant : float [s]
        First-order lag from commanded to actual rotor thrust.
    drag : float [N / (m/s)^2]
        Quadratic drag: force ``-drag * |v| v``.
    gravity : float [m/s^2]
    thrust_to_weight : float [-]
        The rotors' largest total thrust over the weight, in (1, 100]. Each
        rotor delivers ``0 .. thrust_to_weight m g / 4`` N (:attr:`max_rotor_thrust`; rotors do
        not reverse): the default 2.0 is a common ratio of small research quadrotors and gives
        the 1.023 kg vehicle 5.02 N per rotor, twice its hover share (2.52 N at 10 m/s). The
        cascade's rotor commands saturate at these limits
        (:func:`lfexplorer.formation.uav.dynamics.rotor_commands`).
    """

    mass: float = 1.023
    inertia_xx: float = 0.0095
    inertia_yy: float = 0.0095
    inertia_zz: float = 0.0186
    arm: float = 0.222
    yaw_moment: float = 0.0135
    motor_time_constant: float = 0.03
    drag: float = 0.0069
    gravity: float = 9.81
    thrust_to_weight: float = 2.0

    def __post_init__(self):
        _require_positive(
            self,
            (
                "mass",
                "inertia_xx",
                "inertia_yy",
                "inertia_zz",
                "arm",
                "yaw_moment",
                "motor_time_constant",
                "gravity",
            ),
        )
        real_in_range("drag", self.drag, low=0.0)
        real_in_range("thrust_to_weight", self.thrust_to_weight, low=1.0, high=100.0, low_open=True)

    @property
    def max_rotor_thrust(self) -> float:
        """Largest thrust of one rotor [N]: ``thrust_to_weight m g / 4``."""
        return self.thrust_to_weight * self.mass * self.gravity / 4.0

    @property
    def min_rotor_thrust(self) -> float:
        """Smallest thrust of one rotor [N]: 0 (the rotors do not reverse)."""
        return 0.0


@dataclass(frozen=True)
class ControllerGains:
    """Gains of one vehicle's control cascade.

    * Attitude (roll, pitch): angular acceleration ``w_att^2 (angle_cmd - angle) - 2 zeta_att
      w_att rate``, times the inertia, gives the torque.
    * Yaw rate: torque ``I_zz k_yaw_rate (omega_ref - r)``.
    * Velocity in the heading frame (x forward, y left): pitch command
      ``theta_ff(v_ref) + k_velocity e_x + k_velocity_integral int e_x``, roll command the same
      on e_y with the opposite sign; ``theta_ff`` is the trim pitch of the commanded speed.
      (The derivative term of the paper's PID is zero here: the attitude loop damps.)
    * Altitude: vertical acceleration ``k_altitude (h_ref - h) - k_climb v_z``, thrust
      ``m (g + a_z) / (cos roll cos pitch)``.

    Attributes
    ----------
    attitude_bandwidth : float [rad/s]
    attitude_damping : float [-]
    yaw_rate : float [1/s]
    velocity : float [rad / (m/s)]
    velocity_integral : float [rad / m]
    altitude : float [1/s^2]
    climb : float [1/s]
    """

    attitude_bandwidth: float = 10.0
    attitude_damping: float = 0.8
    yaw_rate: float = 8.0
    velocity: float = 0.25
    velocity_integral: float = 0.08
    altitude: float = 4.0
    climb: float = 4.0

    def __post_init__(self):
        _require_positive(
            self,
            (
                "attitude_bandwidth",
                "attitude_damping",
                "yaw_rate",
                "velocity",
                "altitude",
                "climb",
            ),
        )
        real_in_range("velocity_integral", self.velocity_integral, low=0.0)
