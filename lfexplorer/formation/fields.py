"""The scenario's fields: one registry for validation, the CLI, the report, sweeps and the
dashboard.

:data:`MEANINGS` says, for every plain field of :class:`~lfexplorer.formation.scenario.Scenario`
and for every parameter of its vehicle and controller (dotted names such as
``"controller.velocity"`` or ``"vehicle.mass"``), its unit, what it means and which values the
model accepts (:class:`Meaning`); ``Scenario.__post_init__`` checks them, the CLI builds its
options and the report its table from them. :func:`field_value` reads any of these names from a
scenario and :func:`replace_fields` sets them. :data:`FIELDS` are the numeric fields an
interface offers as sliders, with the range offered and the slider's step (:class:`Field`), and
:data:`ADVANCED_FIELDS` the vehicle's and the controller's (the dashboard's "advanced" section);
the core accepts wider values, and the interfaces warn outside these ranges, where the analysis
was never measured.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from .._validation import (
    ArgumentError,
    ArgumentTypeError,
    choice,
    integer_in_range,
    real_in_range,
)
from ..engine import DELAY_COVERS
from .uav.params import ControllerGains, QuadcopterParameters
from .uav.topology import MAX_VEHICLES, TOPOLOGIES
from .uav.turbulence import TURBULENCE_LEVELS

#: How the link delays are analysed: exact time shifts with delay cells, or the cover IQC.
DELAY_MODELS = ("shift", "cover")
#: Which vehicles the wind pushes: the leader only (the paper's), or each vehicle its own gust.
WINDS = ("leader", "all")
#: What a gust is: any unit-energy force, or Dryden turbulence (white input through filters).
GUST_MODELS = ("flat", "dryden")


@dataclass(frozen=True)
class Meaning:
    """What one scenario field is and which values the model accepts.

    Attributes
    ----------
    unit : str
        Unit ('' if none).
    text : str
        What the field means, one phrase (the report's table, the CLI's help).
    kind : {float, int, bool, str, tuple}
        The value's type (a tuple is a structure the Scenario checks itself).
    low, high : float or None
        Accepted range (None: unbounded), ends excluded where ``low_open`` / ``high_open``.
    choices : tuple of str, optional
        The accepted strings.
    optional : bool
        None is accepted too ("auto").
    """

    unit: str
    text: str
    kind: type = float
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    choices: tuple | None = None
    optional: bool = False

    def check(self, name: str, value):
        """``value`` after checking it (errors name ``name``, the value and what is allowed)."""
        if value is None and self.optional:
            return value
        if self.kind is tuple:  # a structure the Scenario checks itself (a tree, a geometry)
            return value
        if self.choices is not None:
            return choice(name, value, self.choices)
        if self.kind is bool:
            if not isinstance(value, bool | np.bool_):
                raise ArgumentTypeError(name, f"{name} must be True or False; got {value!r}")
            return value
        if self.kind is int:
            low = -(2**63) if self.low is None else int(self.low)
            high = None if self.high is None else int(self.high)
            return integer_in_range(name, value, low=low, high=high)
        low = -math.inf if self.low is None else self.low
        high = math.inf if self.high is None else self.high
        return real_in_range(
            name, value, low=low, high=high, low_open=self.low_open, high_open=self.high_open
        )


#: Every plain field of ``Scenario``: unit, meaning, accepted values.
MEANINGS = {
    "bound": Meaning(
        "",
        "relative dynamic uncertainty ||Delta_i||_inf of each vehicle, in [0, 1)",
        low=0.0,
        high=1.0,
        high_open=True,
    ),
    # At most the horizon too: Scenario checks that pair.
    "max_delay": Meaning("s", "largest link delay tau_max, >= 0 and at most T", low=0.0),
    "horizon": Meaning("s", "mission length T, > 0", low=0.0, low_open=True),
    "separation": Meaning("m", "formation distance d_ref, > 0", low=0.0, low_open=True),
    "bearing_deg": Meaning(
        "deg",
        "formation bearing phi_ref, in (-90, 90)",
        low=-90.0,
        high=90.0,
        low_open=True,
        high_open=True,
    ),
    "k_v": Meaning("1/s", "formation gain from the forward error to the speed, >= 0", low=0.0),
    "k_omega": Meaning(
        "rad/(s m)", "formation gain from the lateral error to the yaw rate, >= 0", low=0.0
    ),
    "speed": Meaning("m/s", "formation speed, > 0", low=0.0, low_open=True),
    "altitude": Meaning("m", "flight altitude"),
    "basis_order": Meaning(
        "", "IQC basis order of each vehicle's uncertainty, 0 to 6", kind=int, low=0, high=6
    ),
    "basis_pole": Meaning(
        "rad/s", "IQC basis pole of each vehicle's uncertainty, < 0", high=0.0, high_open=True
    ),
    "delay_cover": Meaning(
        "", "magnitude cover of the delay in the IQC", kind=str, choices=DELAY_COVERS
    ),
    "delay_basis_order": Meaning(
        "", "IQC basis order of the delay, 0 to 6", kind=int, low=0, high=6
    ),
    "delay_basis_pole": Meaning(
        "rad/s",
        "IQC basis pole of the delay, < 0; auto: -1/tau_max clipped to [-10, -0.5]",
        high=0.0,
        high_open=True,
        optional=True,
    ),
    "nonexpansive": Meaning("", "also use the delay's non-expansiveness IQC", kind=bool),
    "vehicles": Meaning(
        "", "number of vehicles N, the leader included", kind=int, low=2, high=MAX_VEHICLES
    ),
    "topology": Meaning(
        "",
        "who follows whom: chain, star, V (two echelon wings) or tree (with parents)",
        kind=str,
        choices=TOPOLOGIES,
    ),
    "observed": Meaning(
        "",
        "the follower (1 .. N-1) whose deviation is bounded; auto: the last",
        kind=int,
        optional=True,  # its range depends on vehicles: Scenario checks it
    ),
    "parents": Meaning(
        "",
        "any tree: the vehicle each follower follows (the leader is 0); auto: the topology's",
        kind=tuple,
        optional=True,
    ),
    "geometry": Meaning(
        "m, deg",
        "each follower's (separation, bearing) behind the vehicle it follows; auto: the "
        "topology's rule",
        kind=tuple,
        optional=True,
    ),
    "delay_model": Meaning(
        "",
        "how the analysis treats the link delays: exact time shifts with delay cells, or the "
        "delay cover IQC",
        kind=str,
        choices=DELAY_MODELS,
    ),
    "wind": Meaning(
        "",
        "which vehicles the wind pushes: the leader only, or all (each its own gust, the "
        "gusts sharing the unit energy)",
        kind=str,
        choices=WINDS,
    ),
    "gust_model": Meaning(
        "",
        "what a gust is: any unit-energy force (flat), or Dryden turbulence (a unit-energy "
        "white input through the MIL-F-8785C shaping filters)",
        kind=str,
        choices=GUST_MODELS,
    ),
    "turbulence": Meaning(
        "",
        "the Dryden turbulence level (wind at 20 ft: light 15, moderate 30, severe 45 kt)",
        kind=str,
        choices=TURBULENCE_LEVELS,
    ),
}


#: The scenario's parameter groups: ``"<group>.<attribute>"`` names ``attribute`` of
#: ``Scenario.<group>``.
PARAMETER_GROUPS = {"vehicle": QuadcopterParameters, "controller": ControllerGains}

_POSITIVE = {"low": 0.0, "low_open": True}
#: The vehicle's and the controller's parameters (dotted names), as :data:`MEANINGS` has them.
PARAMETER_MEANINGS = {
    "vehicle.mass": Meaning("kg", "vehicle mass, > 0", **_POSITIVE),
    "vehicle.inertia_xx": Meaning("kg m^2", "roll moment of inertia, > 0", **_POSITIVE),
    "vehicle.inertia_yy": Meaning("kg m^2", "pitch moment of inertia, > 0", **_POSITIVE),
    "vehicle.inertia_zz": Meaning("kg m^2", "yaw moment of inertia, > 0", **_POSITIVE),
    "vehicle.arm": Meaning("m", "distance from the centre to each rotor, > 0", **_POSITIVE),
    "vehicle.yaw_moment": Meaning(
        "m", "rotor reaction torque about z per newton of rotor thrust, > 0", **_POSITIVE
    ),
    "vehicle.motor_time_constant": Meaning(
        "s", "first-order lag from commanded to actual rotor thrust, > 0", **_POSITIVE
    ),
    "vehicle.drag": Meaning(
        "N/(m/s)^2", "quadratic drag coefficient (force -drag |v| v), >= 0", low=0.0
    ),
    "vehicle.gravity": Meaning("m/s^2", "gravitational acceleration, > 0", **_POSITIVE),
    "vehicle.thrust_to_weight": Meaning(
        "",
        "the rotors' largest total thrust over the weight (each rotor 0 .. ratio m g / 4 N; "
        "the commands saturate there), in (1, 100]",
        low=1.0,
        low_open=True,
        high=100.0,
    ),
    "controller.attitude_bandwidth": Meaning(
        "rad/s", "natural frequency of the roll and pitch loops, > 0", **_POSITIVE
    ),
    "controller.attitude_damping": Meaning(
        "", "damping ratio of the roll and pitch loops, > 0", **_POSITIVE
    ),
    "controller.yaw_rate": Meaning("1/s", "gain of the yaw-rate loop, > 0", **_POSITIVE),
    "controller.velocity": Meaning(
        "rad/(m/s)",
        "inner velocity loop: tilt commanded per m/s of speed error, > 0",
        **_POSITIVE,
    ),
    "controller.velocity_integral": Meaning(
        "rad/m", "inner velocity loop: tilt commanded per metre of integrated error, >= 0", low=0.0
    ),
    "controller.altitude": Meaning(
        "1/s^2", "altitude loop: vertical acceleration per metre of height error, > 0", **_POSITIVE
    ),
    "controller.climb": Meaning(
        "1/s", "altitude loop: vertical acceleration per m/s of climb rate, > 0", **_POSITIVE
    ),
}
MEANINGS.update(PARAMETER_MEANINGS)


def field_value(scenario, name: str):
    """The value of field ``name`` of ``scenario``: a plain field (``"horizon"``) or a dotted
    parameter of its vehicle or controller (``"controller.velocity"``)."""
    group, attribute = _split(name)
    return getattr(scenario if group is None else getattr(scenario, group), attribute)


def replace_fields(scenario, values):
    """``scenario`` with the fields ``values`` (name -> value) replaced and checked.

    Dotted names set one parameter of the vehicle or the controller
    (``{"controller.velocity": 0.5}``); a whole group given as well (``"controller"``) is the
    one they change. Errors name the field as given (``controller.velocity must be in (0,
    inf]; got -1``).
    """
    plain, grouped = {}, {}
    for name, value in values.items():
        group, attribute = _split(name)
        if group is None:
            plain[name] = value
        else:
            grouped.setdefault(group, {})[attribute] = value
    for group, changes in grouped.items():
        owner = plain.get(group, getattr(scenario, group))
        try:
            plain[group] = dataclasses.replace(owner, **changes)
        except (ArgumentError, ArgumentTypeError) as error:
            dotted = f"{group}.{error.argument}"
            raise type(error)(dotted, f"{group}.{error}") from None
    return dataclasses.replace(scenario, **plain)


def differs_in_numbers_only(previous, scenario) -> bool:
    """Whether ``scenario`` is ``previous`` with other values of the numeric fields
    (:data:`ALL_FIELDS`) only, b on the same side of 0 (b = 0 drops the rotor IQCs): the
    same formation and uncertainty structure, so that ``previous``'s multipliers fit it."""
    numbers = {name: field_value(scenario, name) for name in ALL_FIELDS}
    if replace_fields(previous, numbers) != scenario:
        return False
    return (previous.bound > 0) == (scenario.bound > 0)


def _split(name: str) -> tuple[str | None, str]:
    """``(group, attribute)`` of a dotted parameter name, ``(None, name)`` of a plain one."""
    if not isinstance(name, str):
        raise ArgumentTypeError("name", f"a field name must be a string; got {name!r}")
    group, dot, attribute = name.partition(".")
    if not dot:
        return None, name
    kind = PARAMETER_GROUPS.get(group)
    if kind is None or attribute not in {f.name for f in dataclasses.fields(kind)}:
        examples = ", ".join(list(PARAMETER_MEANINGS)[:2])
        raise ArgumentError(
            "name",
            f"{name!r} is not a parameter of the scenario: dotted names are the vehicle's or "
            f"the controller's parameters ({examples}, ...: lfexplorer.formation.fields."
            "PARAMETER_MEANINGS lists them)",
        )
    return group, attribute


@dataclass(frozen=True)
class Field:
    """One numeric scenario field an interface offers as a slider.

    Attributes
    ----------
    name : str
        The ``Scenario`` attribute (a key of :data:`MEANINGS`, which gives its unit).
    low, high : float
        The range interfaces offer (``high`` excluded when ``open_high``).
    step : float
        The dashboard slider's step (and the sweep's neighbour spacing).
    text : str
        Human label, e.g. "uncertainty bound b".
    nested : bool
        True when a larger value gives a larger uncertainty set (b, tau_max): a bound for a
        larger value is then a valid bound for a smaller one.
    open_high : bool
        The upper end is excluded (b < 0.6 keeps the loop well clear of 1).
    """

    name: str
    low: float
    high: float
    step: float
    text: str
    nested: bool = False
    open_high: bool = False

    @property
    def decimals(self) -> int:
        """Decimals that show every value on the slider's grid (2 at least)."""
        return max(2, -math.floor(math.log10(self.step) + 1e-9))

    @property
    def parameter(self) -> str:
        """The name as a Python identifier (``controller.velocity`` -> ``controller_velocity``):
        the dashboard's parameter."""
        return self.name.replace(".", "_")

    @property
    def unit(self) -> str:
        """Unit ('' if none), from :data:`MEANINGS`."""
        return MEANINGS[self.name].unit

    @property
    def label(self) -> str:
        """``"text [unit]"`` (or the text alone without a unit)."""
        return f"{self.text} [{self.unit}]" if self.unit else self.text

    def allows(self, value: float) -> bool:
        """Whether ``value`` lies in the range interfaces offer."""
        above = value < self.high if self.open_high else value <= self.high
        return self.low <= value and above

    def range_text(self) -> str:
        """``"[low, high]"`` or ``"[low, high)"``."""
        close = ")" if self.open_high else "]"
        return f"[{self.low:g}, {self.high:g}{close}"


#: The numeric scenario fields, in the order the dashboard shows them.
FIELDS = {
    field.name: field
    for field in (
        Field("bound", 0.0, 0.6, 0.01, "uncertainty bound b", nested=True, open_high=True),
        Field("max_delay", 0.0, 1.5, 0.05, "delay margin tau_max", nested=True),
        Field("horizon", 2.0, 40.0, 1.0, "horizon T"),
        Field("k_v", 0.05, 2.0, 0.05, "speed gain K_v"),
        Field("k_omega", 0.05, 2.0, 0.05, "turn gain K_omega"),
        Field("separation", 0.5, 10.0, 0.1, "separation d_ref"),
        Field("bearing_deg", -80.0, 80.0, 1.0, "bearing phi_ref"),
    )
}

#: The vehicle's and the controller's parameters an interface offers (the dashboard's
#: "advanced" section), around the defaults of :class:`ControllerGains` and
#: :class:`QuadcopterParameters`; gravity is left out.
ADVANCED_FIELDS = {
    field.name: field
    for field in (
        Field("controller.velocity", 0.05, 1.0, 0.01, "velocity-loop gain"),
        Field("controller.velocity_integral", 0.0, 0.4, 0.01, "velocity-loop integral gain"),
        Field("controller.attitude_bandwidth", 3.0, 30.0, 0.5, "attitude bandwidth"),
        Field("controller.attitude_damping", 0.3, 1.5, 0.05, "attitude damping"),
        Field("controller.yaw_rate", 2.0, 20.0, 0.5, "yaw-rate gain"),
        Field("controller.altitude", 1.0, 10.0, 0.5, "altitude gain"),
        Field("controller.climb", 1.0, 10.0, 0.5, "climb-rate gain"),
        Field("vehicle.mass", 0.3, 3.0, 0.001, "vehicle mass"),
        Field("vehicle.inertia_xx", 0.002, 0.05, 0.0001, "roll moment of inertia"),
        Field("vehicle.inertia_yy", 0.002, 0.05, 0.0001, "pitch moment of inertia"),
        Field("vehicle.inertia_zz", 0.004, 0.1, 0.0001, "yaw moment of inertia"),
        Field("vehicle.arm", 0.1, 0.5, 0.001, "rotor arm length"),
        Field("vehicle.yaw_moment", 0.005, 0.05, 0.0005, "rotor yaw moment"),
        Field("vehicle.motor_time_constant", 0.005, 0.1, 0.005, "motor time constant"),
        Field("vehicle.drag", 0.0, 0.03, 0.0001, "drag coefficient"),
        Field("vehicle.thrust_to_weight", 1.05, 4.0, 0.05, "thrust-to-weight ratio"),
    )
}

#: Fields that do not enter the linear model (the rotor limits): they move the guaranteed
#: actuator peak's margin and the nonlinear simulator, never the certified drift.
LIMIT_FIELDS = ("vehicle.thrust_to_weight",)

#: Every numeric field an interface offers: the sliders, then the advanced ones.
ALL_FIELDS = {**FIELDS, **ADVANCED_FIELDS}

#: Formation choices beside the numbers: vehicle count (low, high), the named topologies
#: (a "tree" needs parents, which only the API and the CLI take) and where the wind blows.
#: Analysis times on 2 cores grow from seconds (pairs, stars) to minutes (chains of eight and
#: more): the interfaces say how long they expect (:func:`expected_seconds`).
FORMATION_CHOICES = {
    "vehicles": (2, MAX_VEHICLES),
    "topology": ("chain", "star", "V"),
    "wind": WINDS,
    "gust_model": GUST_MODELS,
    "turbulence": TURBULENCE_LEVELS,
}
FORMATION_FIELDS = tuple(FORMATION_CHOICES)

#: The fields that define a scenario for the interfaces (numbers, then formation choices).
SCENARIO_FIELDS = (*FIELDS, *FORMATION_FIELDS)


#: Measured analysis time [s] of the default chain of N vehicles on 2 cores (the benchmark
#: ``benchmarks/bench_formation_size.py``), by the number of vehicles on the analysed path.
MEASURED_SECONDS = {
    2: 5.0,
    3: 13.0,
    4: 24.0,
    5: 60.0,
    6: 90.0,
    7: 116.0,
    8: 166.0,
    9: 237.0,
    10: 352.0,
}


def expected_seconds(vehicles: int) -> float:
    """About how long [s] the analysis of a path of ``vehicles`` vehicles takes on 2 cores:
    :data:`MEASURED_SECONDS`, beyond it extrapolated like the cube of N (one Riccati solve
    costs ~N^3)."""
    if vehicles in MEASURED_SECONDS:
        return MEASURED_SECONDS[vehicles]
    top = max(MEASURED_SECONDS)
    return MEASURED_SECONDS[top] * (vehicles / top) ** 3


#: Measured time [s] of the dashboard's quick first pass (10 multiplier evaluations, no gap
#: proof) of the default chain of N vehicles on 2 cores, from six vehicles on.
QUICK_SECONDS = {6: 45.0, 7: 74.0, 8: 88.0, 10: 222.0}


def quick_seconds(vehicles: int) -> float:
    """About how long [s] the quick first pass of a path of ``vehicles`` vehicles takes on 2
    cores: :data:`QUICK_SECONDS`, between and beyond its entries like the cube of N from the
    nearest one below."""
    below = max((n for n in QUICK_SECONDS if n <= vehicles), default=min(QUICK_SECONDS))
    return QUICK_SECONDS[below] * (vehicles / below) ** 3


def out_of_range(values: dict) -> list[str]:
    """Messages for the ``values`` (field name -> value) outside the interfaces' ranges."""
    messages = []
    for name, value in values.items():
        if name in ALL_FIELDS and not ALL_FIELDS[name].allows(float(value)):
            field = ALL_FIELDS[name]
            messages.append(
                f"{name}={value:g} is outside the range {field.range_text()} the dashboard "
                f"offers for the {field.text}"
            )
        elif name == "vehicles":
            low, high = FORMATION_CHOICES["vehicles"]
            if not low <= int(value) <= high:
                messages.append(
                    f"vehicles={value} is outside the range [{low}, {high}] the dashboard offers"
                )
    return messages
