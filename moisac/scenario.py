"""The scenario: every number of the system model in one frozen dataclass tree.

`Scenario()` is the paper's scenario as `docs/model.md` pins it down. Fields marked *(choice)* in their
comment are this project's assumptions where the paper is silent; they are ordinary fields, so any
of them can be overridden::

    sc = Scenario().with_overrides({"bs.antennas": 8, "bs.power_dbm": 35})
    sc = Scenario.from_dict({"uav": {"altitude": 60}})
    assert Scenario.from_dict(sc.to_dict()) == sc

Every bad value (unknown key, wrong type, impossible value) raises one `ConfigError` naming the
dotted field and the value. Beside types, values must make physical sense: finite everywhere,
P_max in `POWER_DBM`, T in 1..`MAX_SLOTS`, positions inside the area, speeds > 0, counts >= 1
(and below the ``MAX_*`` bounds of this module).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import typing
from dataclasses import dataclass, field
from typing import Any, Literal, Mapping, Sequence

Vec3 = tuple[float, float, float]

__all__ = [
    "ConfigError",
    "Scenario",
    "Geometry",
    "Channel",
    "BS",
    "IRS",
    "UAV",
    "Users",
    "Reward",
    "Horizon",
    "MDP",
]


class ConfigError(ValueError):
    """A bad configuration value. `field` is the dotted key, `value` the offending value.

    `source` names the file it came from, when the caller knows it (the CLI and study runner set it).
    """

    def __init__(self, field: str, value: Any, expected: str, source: str | None = None):
        self.field = field
        self.value = value
        self.expected = expected
        self.source = source
        super().__init__(self._text())

    def _text(self) -> str:
        where = f"{self.source}: " if self.source else ""
        return f"{where}{self.field}: expected {self.expected}, got {self.value!r}"

    def with_source(self, source: str) -> "ConfigError":
        return ConfigError(self.field, self.value, self.expected, source)

    def __str__(self) -> str:  # keep the message in sync after with_source
        return self._text()


class UnknownName(ConfigError):
    """A name that is not one of `names` (a method, a study): one line with the closest name first,
    ``--algo: unknown method 'ddgp'; did you mean ddpg?; ...`` (else the names it expects)."""

    def __init__(self, field: str, value: str, names: Sequence[str], what: str, more: str = "",
                 source: str | None = None):
        import difflib

        self.names, self.what, self.more = list(names), what, more
        lower = {n.lower(): n for n in self.names}
        close = difflib.get_close_matches(str(value).lower(), list(lower), n=1, cutoff=0.6)
        self.close = lower[close[0]] if close else None
        super().__init__(field, value, f"a {what}: {', '.join(self.names)}", source)

    def _text(self) -> str:
        where = f"{self.source}: " if self.source else ""
        tail = f"did you mean {self.close}?" if self.close else f"expected one of: {', '.join(self.names)}"
        return f"{where}{self.field}: unknown {self.what} {self.value!r}; {tail}" + (f" ({self.more})" if self.more else "")

    def with_source(self, source: str) -> "UnknownName":
        return UnknownName(self.field, self.value, self.names, self.what, self.more, source)


def _check(ok: bool, name: str, value: Any, expected: str) -> None:
    if not ok:
        raise ConfigError(name, value, expected)


def _finite(x: float) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _count(x: Any, hi: int) -> bool:
    return isinstance(x, numbers.Integral) and not isinstance(x, bool) and 1 <= x <= hi


# Ranges with physical sense (validation at the boundary): beyond them the model overflows or means nothing.
POWER_DBM = (-30.0, 60.0)  # P_max: 1 uW .. 1 kW
NOISE_DBM = (-200.0, 30.0)  # sigma^2
MAX_SLOTS = 100_000  # T
MAX_ANTENNAS = 1024  # M
MAX_IRS_SIDE = 256  # Lx, Ly (L = Lx Ly <= MAX_IRS_ELEMENTS)
MAX_IRS_ELEMENTS = 4096
MAX_USERS = 256  # N
MAX_EXTENT = 1e6  # x_max, y_max, altitudes, |coordinates| in m
MAX_SPEED = 343.0  # m/s: v_max and walk_speed below the speed of sound (a rotary-wing model)


# ----------------------------------------------------------------------------------------------
# Sections. Each validates itself; `prefix` is its dotted name, for error messages.
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Geometry:
    """The service area [0, x_max] x [0, y_max] (Table I's "X_min 300 m" is X_max) and the target."""

    x_max: float = 300.0
    y_max: float = 300.0
    target: Vec3 = (140.0, 230.0, 0.0)  # (choice) target position q_g; its direct BS link is blocked

    def validate(self, p: str) -> None:
        _check(_finite(self.x_max) and 0 < self.x_max <= MAX_EXTENT, f"{p}.x_max", self.x_max,
               f"a number in (0, {MAX_EXTENT:g}] (m)")
        _check(_finite(self.y_max) and 0 < self.y_max <= MAX_EXTENT, f"{p}.y_max", self.y_max,
               f"a number in (0, {MAX_EXTENT:g}] (m)")
        _check(self.inside(self.target), f"{p}.target", self.target,
               f"a point inside [0, {self.x_max}] x [0, {self.y_max}] with z >= 0")

    def inside(self, q: tuple[float, ...]) -> bool:
        if len(q) != 3 or not all(_finite(c) for c in q):
            return False
        x, y, z = q
        return 0 <= x <= self.x_max and 0 <= y <= self.y_max and 0 <= z <= MAX_EXTENT


@dataclass(frozen=True)
class Channel:
    """Path loss, Rician fading and noise (Eqs. 1-4, Table I)."""

    L0: float = 1e-3  # channel power gain at 1 m
    iota_bu: float = 4.6  # path-loss exponent BS -> user
    iota_br: float = 2.2  # BS -> IRS
    iota_ru: float = 2.2  # IRS -> user
    rician_factor: float = 1.0  # eta^bu, linear
    noise_dbm: float = -90.0  # sigma^2

    def validate(self, p: str) -> None:
        _check(_finite(self.L0) and self.L0 > 0, f"{p}.L0", self.L0, "a finite number > 0")
        for name in ("iota_bu", "iota_br", "iota_ru"):
            v = getattr(self, name)
            _check(_finite(v) and v >= 0, f"{p}.{name}", v, "a finite number >= 0")
        _check(_finite(self.rician_factor) and self.rician_factor >= 0, f"{p}.rician_factor",
               self.rician_factor, "a finite number >= 0 (linear)")
        lo, hi = NOISE_DBM
        _check(_finite(self.noise_dbm) and lo <= self.noise_dbm <= hi, f"{p}.noise_dbm", self.noise_dbm,
               f"a number in [{lo:g}, {hi:g}] (dBm)")

    @property
    def noise_power(self) -> float:
        """sigma^2 in W."""
        return 10 ** ((self.noise_dbm - 30) / 10)


@dataclass(frozen=True)
class BS:
    """The base station: an M-antenna ULA along x with half-wavelength spacing."""

    antennas: int = 4  # M
    power_dbm: float = 30.0  # P_max (choice: the paper gives none)
    position: Vec3 = (100.0, 150.0, 10.0)  # (choice) q_b

    def validate(self, p: str) -> None:
        _check(_count(self.antennas, MAX_ANTENNAS), f"{p}.antennas", self.antennas,
               f"an integer in 1..{MAX_ANTENNAS}")
        lo, hi = POWER_DBM
        _check(_finite(self.power_dbm) and lo <= self.power_dbm <= hi, f"{p}.power_dbm", self.power_dbm,
               f"a number in [{lo:g}, {hi:g}] (dBm)")
        _check(len(self.position) == 3 and all(_finite(c) and abs(c) <= MAX_EXTENT for c in self.position)
               and self.position[2] >= 0, f"{p}.position", self.position,
               f"three coordinates within +-{MAX_EXTENT:g} m with z >= 0")

    @property
    def p_max(self) -> float:
        """P_max in W."""
        return 10 ** ((self.power_dbm - 30) / 10)


@dataclass(frozen=True)
class IRS:
    """The UAV-carried IRS: a horizontal Lx x Ly UPA, half-wavelength spacing, y index fastest."""

    lx: int = 4
    ly: int = 4

    def validate(self, p: str) -> None:
        _check(_count(self.lx, MAX_IRS_SIDE), f"{p}.lx", self.lx, f"an integer in 1..{MAX_IRS_SIDE}")
        _check(_count(self.ly, MAX_IRS_SIDE), f"{p}.ly", self.ly, f"an integer in 1..{MAX_IRS_SIDE}")
        _check(self.lx * self.ly <= MAX_IRS_ELEMENTS, f"{p}.ly", self.ly,
               f"at most {MAX_IRS_ELEMENTS} elements in all (lx = {self.lx})")

    @property
    def elements(self) -> int:
        return self.lx * self.ly


@dataclass(frozen=True)
class UAV:
    """UAV kinematics and the rotary-wing propulsion model of Eq. 16 (Table I)."""

    start: tuple[float, float] = (0.0, 300.0)  # (x, y) at t = 0; Fig. 10 also uses (300, 0)
    altitude: float = 40.0  # z_r, fixed
    v_max: float = 30.0  # m/s
    p_a: float = 79.85  # blade profile power in hover, W (Table I's P_s)
    p_b: float = 88.63  # induced power in hover, W (P_m)
    v_tip: float = 120.0  # rotor blade tip speed, m/s (U_r)
    v_a: float = 4.03  # mean rotor induced velocity in hover, m/s (V_h)
    d_0: float = 0.6  # fuselage drag ratio
    rho: float = 1.225  # air density, kg/m^3
    solidity: float = 0.05  # rotor solidity s (Table I's z)
    disc_area: float = 0.503  # rotor disc area A, m^2 (Table I's G)

    def validate(self, p: str) -> None:
        _check(len(self.start) == 2 and all(_finite(c) for c in self.start), f"{p}.start", self.start,
               "two finite coordinates")
        _check(_finite(self.altitude) and 0 < self.altitude <= MAX_EXTENT, f"{p}.altitude", self.altitude,
               f"a number in (0, {MAX_EXTENT:g}] (m)")
        _check(_finite(self.v_max) and 0 < self.v_max <= MAX_SPEED, f"{p}.v_max", self.v_max,
               f"a number in (0, {MAX_SPEED:g}] (m/s)")
        for name in ("p_a", "p_b", "v_tip", "v_a", "d_0", "rho", "solidity", "disc_area"):
            v = getattr(self, name)
            ok = _finite(v) and (v > 0 if name in ("v_tip", "v_a") else v >= 0)
            _check(ok, f"{p}.{name}", v, "a finite number > 0" if name in ("v_tip", "v_a")
                   else "a finite number >= 0")


@dataclass(frozen=True)
class Users:
    """The N ground users. Static at `positions` by default."""

    positions: tuple[Vec3, ...] = ((180.0, 190.0, 0.0), (200.0, 160.0, 0.0), (170.0, 130.0, 0.0))  # (choice)
    placement: Literal["fixed", "random"] = "fixed"  # "random": uniform in the area at every reset
    mobility: Literal["static", "random_walk"] = "static"  # "random_walk": a step of walk_speed*t_d per slot
    walk_speed: float = 1.0  # m/s, for random_walk (choice)

    def validate(self, p: str) -> None:
        _check(1 <= len(self.positions) <= MAX_USERS, f"{p}.positions", self.positions,
               f"1..{MAX_USERS} users")
        for i, q in enumerate(self.positions):
            _check(len(q) == 3 and all(_finite(c) for c in q), f"{p}.positions[{i}]", q, "three finite coordinates")
        _check(_finite(self.walk_speed) and 0 <= self.walk_speed <= MAX_SPEED, f"{p}.walk_speed", self.walk_speed,
               f"a number in [0, {MAX_SPEED:g}] (m/s)")

    @property
    def count(self) -> int:
        return len(self.positions)


@dataclass(frozen=True)
class Reward:
    """r = zeta1 eta1 R^U + zeta2 eta2 G' + zeta3 eta3 E' - PV (Eq. 24 with the Fig. 9 weights)."""

    eta: tuple[float, float, float] = (1.0, 0.1, 2.0)  # (choice) magnitude alignment, eta2 per dB
    zeta: tuple[float, float, float] = (1.0, 1.0, 1.0)  # importance weights; (1, 1, 1) is the plain reward
    penalty: float = 50.0  # PV for a move that leaves the area (Table I's p_o)
    gain_floor_db: float = -150.0  # (choice) G' = 10 log10(max(G, floor)), so G = 0 gives no -inf

    def validate(self, p: str) -> None:
        _check(all(_finite(e) for e in self.eta), f"{p}.eta", self.eta, "three finite numbers")
        _check(all(_finite(z) and z >= 0 for z in self.zeta) and sum(self.zeta) > 0, f"{p}.zeta",
               self.zeta, "three finite weights >= 0, not all zero")
        _check(_finite(self.penalty) and self.penalty >= 0, f"{p}.penalty", self.penalty,
               f"a number in [0, {MAX_SPEED:g}] (m/s)")
        _check(_finite(self.gain_floor_db), f"{p}.gain_floor_db", self.gain_floor_db, "a finite number (dB)")


@dataclass(frozen=True)
class Horizon:
    """T slots of t_d seconds."""

    slots: int = 100  # T
    slot_duration: float = 1.0  # t_d, s

    def validate(self, p: str) -> None:
        _check(_count(self.slots, MAX_SLOTS), f"{p}.slots", self.slots, f"an integer in 1..{MAX_SLOTS}")
        _check(_finite(self.slot_duration) and self.slot_duration > 0, f"{p}.slot_duration",
               self.slot_duration, "a finite number > 0")


@dataclass(frozen=True)
class MDP:
    """How the paper's MDP is read where it is open."""

    # (choice) Eq. 15 puts q_r[t] after the slot-t move, so the slot is scored at the new position;
    # "before_move" scores it where the UAV was when it chose the action.
    evaluate_at: Literal["after_move", "before_move"] = "after_move"

    def validate(self, p: str) -> None:
        pass


@dataclass(frozen=True)
class Scenario:
    """The whole scenario. `Scenario()` is the paper's."""

    geometry: Geometry = field(default_factory=Geometry)
    channel: Channel = field(default_factory=Channel)
    bs: BS = field(default_factory=BS)
    irs: IRS = field(default_factory=IRS)
    uav: UAV = field(default_factory=UAV)
    users: Users = field(default_factory=Users)
    reward: Reward = field(default_factory=Reward)
    horizon: Horizon = field(default_factory=Horizon)
    mdp: MDP = field(default_factory=MDP)

    def __post_init__(self) -> None:
        self.validate()

    # -- validation -------------------------------------------------------------------------------
    def validate(self) -> None:
        for f in dataclasses.fields(self):
            section = getattr(self, f.name)
            _check(isinstance(section, _SECTIONS[f.name]), f.name, section,
                   f"a {_SECTIONS[f.name].__name__} section")
            section.validate(f.name)
        g = self.geometry
        x, y = self.uav.start
        _check(0 <= x <= g.x_max and 0 <= y <= g.y_max, "uav.start", self.uav.start,
               f"a point inside the area [0, {g.x_max}] x [0, {g.y_max}]")
        for i, q in enumerate(self.users.positions):
            _check(g.inside(q), f"users.positions[{i}]", q,
                   f"a point inside [0, {g.x_max}] x [0, {g.y_max}] with z >= 0")
        _check(self.uav.altitude > self.bs.position[2], "uav.altitude", self.uav.altitude,
               f"an altitude above the BS (z_b = {self.bs.position[2]}), so that d_br > 0")

    # -- derived sizes ------------------------------------------------------------------------------
    @property
    def M(self) -> int:
        return self.bs.antennas

    @property
    def N(self) -> int:
        return self.users.count

    @property
    def L(self) -> int:
        return self.irs.elements

    @property
    def action_dim(self) -> int:
        """2MN (Re W, Im W) + L phases + speed + yaw."""
        return 2 * self.M * self.N + self.L + 2

    @property
    def obs_dim(self) -> int:
        """t, q_r, q_u_1..q_u_N, q_g."""
        return 1 + 3 + 3 * self.N + 3

    def shape_key(self) -> tuple[int, int, int]:
        """Scenarios with the same key can be stacked in one batched environment."""
        return (self.M, self.N, self.L)

    # -- dicts and overrides ---------------------------------------------------------------------
    def to_dict(self) -> dict[str, dict[str, Any]]:
        """Nested plain dict (tuples become lists), the inverse of `from_dict`."""
        def plain(v: Any) -> Any:
            return [plain(x) for x in v] if isinstance(v, tuple) else v
        return {f.name: {k: plain(v) for k, v in dataclasses.asdict(getattr(self, f.name)).items()}
                for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None = None) -> "Scenario":
        """Build from a nested dict, a dotted-key dict (``{"bs.antennas": 8}``) or a mix of both."""
        return cls().with_overrides(d or {})

    def with_overrides(self, overrides: Mapping[str, Any]) -> "Scenario":
        """A new scenario with the given (nested or dotted) fields replaced."""
        flat = _flatten(overrides)
        sections: dict[str, dict[str, Any]] = {}
        for key, value in flat.items():
            parts = key.split(".")
            if parts[0] not in _SECTIONS:  # the key is what is wrong, not its value: name it as unknown
                raise UnknownName(key, key, Scenario.field_names(), "scenario field")
            sec_cls = _SECTIONS[parts[0]]
            if len(parts) != 2:
                raise ConfigError(key, value, f"a field '{parts[0]}.<name>' with <name> one of "
                                              f"{[f.name for f in dataclasses.fields(sec_cls)]}")
            hints = typing.get_type_hints(sec_cls)
            if parts[1] not in hints:
                raise UnknownName(key, key, [f"{parts[0]}.{f}" for f in sorted(hints)], "scenario field")
            sections.setdefault(parts[0], {})[parts[1]] = _coerce(key, value, hints[parts[1]])
        kwargs = {name: dataclasses.replace(getattr(self, name), **vals) for name, vals in sections.items()}
        return dataclasses.replace(self, **kwargs)

    @staticmethod
    def field_names() -> list[str]:
        """All dotted field names, for help texts and schema checks."""
        return [f"{s}.{f.name}" for s, c in _SECTIONS.items() for f in dataclasses.fields(c)]


_SECTIONS: dict[str, type] = {
    "geometry": Geometry, "channel": Channel, "bs": BS, "irs": IRS, "uav": UAV,
    "users": Users, "reward": Reward, "horizon": Horizon, "mdp": MDP,
}


def _flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    if not isinstance(d, Mapping):
        raise ConfigError(prefix or "<scenario>", d, "a table (mapping) of fields")
    out: dict[str, Any] = {}
    for k, v in d.items():
        if not isinstance(k, str):
            raise ConfigError(f"{prefix}{k!r}", v, "string keys")
        key = f"{prefix}{k}"
        # A mapping under a section name is a nested table; field values are never mappings.
        if isinstance(v, Mapping):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def _coerce(name: str, value: Any, tp: Any) -> Any:
    """Check `value` against the annotation `tp` and return it in canonical form (tuples, floats)."""
    origin = typing.get_origin(tp)
    if tp is bool:
        _check(isinstance(value, bool), name, value, "true or false")
        return value
    if tp is int:
        _check(isinstance(value, int) and not isinstance(value, bool), name, value, "an integer")
        return int(value)
    if tp is float:
        _check(isinstance(value, (int, float)) and not isinstance(value, bool), name, value, "a number")
        return float(value)
    if tp is str:
        _check(isinstance(value, str), name, value, "a string")
        return value
    if origin is Literal:
        choices = typing.get_args(tp)
        _check(value in choices, name, value, f"one of {list(choices)}")
        return value
    if origin is tuple:
        args = typing.get_args(tp)
        _check(isinstance(value, (list, tuple)), name, value, _describe(tp))
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(f"{name}[{i}]", v, args[0]) for i, v in enumerate(value))
        _check(len(value) == len(args), name, value, _describe(tp))
        return tuple(_coerce(f"{name}[{i}]", v, a) for i, (v, a) in enumerate(zip(value, args)))
    raise TypeError(f"unsupported annotation {tp!r} for {name}")  # a bug in this module, not input


coerce = _coerce  # public: the one type checker for every config of the project (hyperparameters too)


def _describe(tp: Any) -> str:
    args = typing.get_args(tp)
    if len(args) == 2 and args[1] is Ellipsis:
        return f"a list of {_describe(args[0])}"
    if typing.get_origin(tp) is tuple:
        return f"a list of {len(args)} numbers"
    return getattr(tp, "__name__", str(tp))
