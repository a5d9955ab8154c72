"""Patient scenarios as data: the six of the paper's Table II, user scenarios from TOML, and their
conversion to the schedule lists of a `_core` job (applied inside the Rust loop, no Python per step).

A scenario is a list of parameter changes and volume shifts, each starting `delay` seconds after the
scenario time `t_scenario` (default 70 s):

    step         p(t) = p_after for t >= t0                                   (tau = 0)
    first order  p(t) = p_after + (p_before - p_after) exp(-(t - t0) / tau)   (tau > 0)
    volume shift V mL moved from one compartment to another (or "outside") as the outflow
                 (V / tau) exp(-(t - t0) / tau) mL/s

A change's target is `absolute` (the parameter's unit), `factor` (times the value just before the
change) or `delta` (added to the patient's base value; converted to an absolute target per patient).

Table II (resistances in dyn*s/cm^5, converted to mmHg*s/mL by dividing by 1333.22):

    rising_pvr   R_pa 100 -> 500, step          falling_pvr  R_pa 100 -> 40, step
    rising_svr   R_sa 1300 -> 2600, step        falling_svr  R_sa 1300 -> 600, step
    exercise     HR 60 -> 80 bpm, R_pa 100 -> 40, R_sa 1300 -> 670, 500 mL from the systemic veins
                 to the right atrium; all first order, tau = 10 s
    postural     300 mL removed from the systemic arteries, first order, tau = 10 s

The readings the paper leaves open (model-reference 7.3) are `Interpretation` fields:

    exercise_hr      'relative' (default): t_c x 0.75, i.e. HR x 4/3 of the patient's own rate, since
                     t_c is randomised per patient; 'absolute': t_c -> 0.75 s (80 bpm) for everyone.
    exercise_volume  'mobilise' (default): vu_sv - 500 mL, first order; it raises the stressed volume so
                     venous return stays up; 'transfer': the literal 500 mL shift sv -> ra (tau 10 s),
                     which leaves the stressed volume unchanged and so acts as a transient only.
    postural         'withdraw' (default): 300 mL shift sa -> outside (tau 10 s), total volume drops;
                     'unstressed': vu_sa + 300 mL, first order (the same loss of stressed volume, but
                     the blood stays in the circulation).

User scenarios (TOML; every key is checked, errors name the field, the value and what is allowed):

    [[scenario]]
    name = "my_vasodilation"            # letters, digits, '_' and '-'; not a Table II name
    description = "optional text"
    [[scenario.change]]                 # one parameter change
    param = "r_sa"
    value_dyn = 800                     # exactly one of value | factor | delta | value_dyn
    tau = 10                            # s; omitted or 0 = step
    delay = 0                           # s after the scenario time (default 0)
    [[scenario.shift]]                  # a volume shift
    from = "sv"                         # la lv ao sa sv vc ra rv pa pu outside
    to = "ra"
    volume_ml = 300
    tau = 10                            # s, > 0
    [[scenario.heart_rate]]             # a heart-rate change, applied through t_c = 60 / HR
    factor = 1.25                       # exactly one of factor | bpm
    tau = 10
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from os import PathLike
from pathlib import Path
from typing import Any, ClassVar, Literal

from lvadcore._spec import as_real, check_choice, param_index, param_specs, unknown_name
from lvadcore.errors import FormatError, InvalidValueError, UnknownNameError

#: dyn*s/cm^5 per mmHg*s/mL.
DYN_PER_MMHG_S_ML = 1333.22
#: Default scenario time and first-order time constant, s [SEED].
T_SCENARIO = 70.0
TAU = 10.0
#: Compartments a volume shift may use.
COMPARTMENTS = ("la", "lv", "ao", "sa", "sv", "vc", "ra", "rv", "pa", "pu", "outside")
#: The Table II scenario names in the paper's order.
TABLE2 = ("rising_pvr", "falling_pvr", "rising_svr", "falling_svr", "exercise", "postural")

ChangeKind = Literal["absolute", "factor", "delta"]
_NAME_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


def dyn(r_dyn_s_cm5: float) -> float:
    """A resistance in dyn*s/cm^5 in mmHg*s/mL."""
    return r_dyn_s_cm5 / DYN_PER_MMHG_S_ML


@dataclass(frozen=True)
class Change:
    """A parameter change: `kind` target `value`, step (tau = 0) or first order (tau > 0 s)."""

    param: str
    kind: ChangeKind
    value: float
    tau: float = 0.0
    delay: float = 0.0

    def spec(self, t_scenario: float, base: Mapping[str, float]) -> tuple[str, float, str, float, float]:
        """The `_core` change tuple; a `delta` becomes an absolute target from the base value."""
        if self.kind == "delta":
            return (self.param, t_scenario + self.delay, "absolute", base[self.param] + self.value, self.tau)
        return (self.param, t_scenario + self.delay, self.kind, self.value, self.tau)


@dataclass(frozen=True)
class Shift:
    """`volume_ml` moved from `source` to `dest` ("outside" for either) with time constant `tau` s."""

    source: str
    dest: str
    volume_ml: float
    tau: float = TAU
    delay: float = 0.0

    def spec(self, t_scenario: float) -> tuple[str, str, float, float, float]:
        return (self.source, self.dest, self.volume_ml, t_scenario + self.delay, self.tau)


@dataclass(frozen=True)
class Scenario:
    """A named scenario: parameter changes and volume shifts relative to the scenario time."""

    name: str
    description: str = ""
    changes: tuple[Change, ...] = ()
    shifts: tuple[Shift, ...] = ()

    def to_specs(
        self, base: Mapping[str, float], t_scenario: float = T_SCENARIO
    ) -> tuple[list[tuple[str, float, str, float, float]], list[tuple[str, str, float, float, float]]]:
        """`(changes, shifts)` for a `_core` job of the patient whose parameters are `base`."""
        return (
            [c.spec(t_scenario, base) for c in self.changes],
            [s.spec(t_scenario) for s in self.shifts],
        )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class Interpretation:
    """The readings of Table II that the paper leaves open (model-reference 7.3); see the module doc."""

    exercise_hr: Literal["relative", "absolute"] = "relative"
    exercise_volume: Literal["mobilise", "transfer"] = "mobilise"
    postural: Literal["withdraw", "unstressed"] = "withdraw"
    tau: float = TAU

    CHOICES: ClassVar[dict[str, tuple[str, ...]]] = {
        "exercise_hr": ("relative", "absolute"),
        "exercise_volume": ("mobilise", "transfer"),
        "postural": ("withdraw", "unstressed"),
    }

    def __post_init__(self) -> None:
        for name, allowed in self.CHOICES.items():
            check_choice(name, getattr(self, name), allowed)
        tau = as_real("tau", self.tau, "finite, > 0 s")
        if tau <= 0:
            raise InvalidValueError(
                f"invalid value for 'tau': {tau:g} (allowed: finite, > 0 s)", "tau", f"{tau:g}", "> 0 s"
            )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def table2(interp: Interpretation | None = None) -> dict[str, Scenario]:
    """The six Table II scenarios under `interp` (default readings when None), by name."""
    it = interp or Interpretation()
    tau = it.tau
    if it.exercise_hr == "relative":
        hr = Change("t_c", "factor", 0.75, tau)
    else:
        hr = Change("t_c", "absolute", 60.0 / 80.0, tau)
    if it.exercise_volume == "mobilise":
        vol_changes: tuple[Change, ...] = (Change("vu_sv", "delta", -500.0, tau),)
        vol_shifts: tuple[Shift, ...] = ()
    else:
        vol_changes, vol_shifts = (), (Shift("sv", "ra", 500.0, tau),)
    if it.postural == "withdraw":
        post_changes: tuple[Change, ...] = ()
        post_shifts: tuple[Shift, ...] = (Shift("sa", "outside", 300.0, tau),)
    else:
        post_changes, post_shifts = (Change("vu_sa", "delta", 300.0, tau),), ()
    out = [
        Scenario("rising_pvr", "R_pa 100 -> 500 dyn*s/cm^5, step", (Change("r_pa", "absolute", dyn(500)),)),
        Scenario("falling_pvr", "R_pa 100 -> 40 dyn*s/cm^5, step", (Change("r_pa", "absolute", dyn(40)),)),
        Scenario(
            "rising_svr", "R_sa 1300 -> 2600 dyn*s/cm^5, step", (Change("r_sa", "absolute", dyn(2600)),)
        ),
        Scenario("falling_svr", "R_sa 1300 -> 600 dyn*s/cm^5, step", (Change("r_sa", "absolute", dyn(600)),)),
        Scenario(
            "exercise",
            f"rest to exercise, first order tau {tau:g} s: HR 60 -> 80 bpm ({it.exercise_hr}), "
            f"R_pa 100 -> 40, R_sa 1300 -> 670 dyn*s/cm^5, 500 mL sv -> ra ({it.exercise_volume})",
            (
                hr,
                Change("r_pa", "absolute", dyn(40), tau),
                Change("r_sa", "absolute", dyn(670), tau),
                *vol_changes,
            ),
            vol_shifts,
        ),
        Scenario(
            "postural",
            f"passive postural change, first order tau {tau:g} s: 300 mL removed from the systemic "
            f"arteries ({it.postural})",
            post_changes,
            post_shifts,
        ),
    ]
    return {s.name: s for s in out}


def select(
    names: str | Sequence[str],
    interp: Interpretation | None = None,
    extra: Iterable[Scenario] = (),
) -> list[Scenario]:
    """Scenarios by name ("all" = Table II plus `extra`), in the order given (comma list or sequence)."""
    known = table2(interp)
    for s in extra:
        known[s.name] = s
    if isinstance(names, str):
        names = [n.strip() for n in names.split(",") if n.strip()]
    if not names:
        raise InvalidValueError(
            "invalid value for 'scenarios': empty (allowed: 'all' or names from " + ", ".join(known) + ")",
            field="scenarios",
            value="",
            allowed="all, " + ", ".join(known),
        )
    out: list[Scenario] = []
    for n in names:
        picked = list(known.values()) if n == "all" else [known[n]] if n in known else None
        if picked is None:
            raise unknown_name("scenario", n, ["all", *known])
        out.extend(s for s in picked if s not in out)
    return out


# -- TOML ------------------------------------------------------------------------------------------

_CHANGE_KEYS = ("param", "value", "factor", "delta", "value_dyn", "tau", "delay")
_SHIFT_KEYS = ("from", "to", "volume_ml", "tau", "delay")
_HR_KEYS = ("factor", "bpm", "tau", "delay")
_SCENARIO_KEYS = ("name", "description", "change", "shift", "heart_rate")


def load_toml(path: str | PathLike[str]) -> list[Scenario]:
    """User scenarios from a TOML file (layout in the module doc)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise FormatError(f"cannot read scenario file {str(p)!r}: {e}", str(p), "", str(e)) from e
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise FormatError(f"malformed TOML in {str(p)!r}: {e}", str(p), "", f"valid TOML ({e})") from e
    return from_dict(data)


def from_dict(data: Mapping[str, Any]) -> list[Scenario]:
    """User scenarios from the parsed TOML document `{"scenario": [{...}, ...]}`."""
    _keys("scenario file", data, ("scenario",))
    items = data.get("scenario")
    if not isinstance(items, list) or not items:
        raise FormatError(
            f"scenario file: 'scenario' is {items!r} (allowed: one or more [[scenario]] tables)",
            "scenario",
            repr(items),
            "[[scenario]]",
        )
    out: list[Scenario] = []
    for i, item in enumerate(items):
        s = _scenario(f"scenario[{i}]", item)
        if s.name in TABLE2 or any(o.name == s.name for o in out):
            raise InvalidValueError(
                f"invalid value for 'scenario[{i}].name': {s.name!r} is already used (allowed: a new name, "
                f"not one of {', '.join(TABLE2)} or an earlier scenario)",
                field=f"scenario[{i}].name",
                value=s.name,
                allowed="a new name",
            )
        out.append(s)
    return out


def _keys(where: str, d: object, allowed: Sequence[str]) -> Mapping[str, Any]:
    if not isinstance(d, Mapping):
        raise FormatError(f"{where}: expected a table, got {d!r}", where, repr(d), "a TOML table")
    for k in d:
        if k not in allowed:
            raise FormatError(
                f"{where}: unknown key {k!r} (allowed: {', '.join(allowed)})",
                f"{where}.{k}",
                k,
                ", ".join(allowed),
            )
    return d


def _list(where: str, v: object) -> list[Any]:
    if v is None:
        return []
    if not isinstance(v, list):
        raise FormatError(
            f"{where}: expected an array of tables ([[...]]), got {v!r}", where, repr(v), "[[...]]"
        )
    return v


def _real(where: str, v: object, lo: float, hi: float, allowed: str, *, lo_open: bool = False) -> float:
    x = as_real(where, v, allowed)
    if x < lo or x > hi or (lo_open and x == lo):
        raise InvalidValueError(
            f"invalid value for {where!r}: {x:g} (allowed: {allowed})", where, f"{x:g}", allowed
        )
    return x


def _timing(where: str, d: Mapping[str, Any], *, need_tau: bool) -> tuple[float, float]:
    tau_allowed = "finite, 0 < tau <= 1000 s" if need_tau else "finite, 0 <= tau <= 1000 s (0 = step)"
    tau = _real(
        f"{where}.tau", d.get("tau", TAU if need_tau else 0.0), 0.0, 1000.0, tau_allowed, lo_open=need_tau
    )
    delay = _real(f"{where}.delay", d.get("delay", 0.0), 0.0, 1e5, "finite, 0 <= delay s")
    return tau, delay


def _one_of(where: str, d: Mapping[str, Any], keys: Sequence[str]) -> str:
    given = [k for k in keys if k in d]
    if len(given) != 1:
        raise FormatError(
            f"{where}: give exactly one of {', '.join(keys)} (got {', '.join(given) or 'none'})",
            where,
            ", ".join(given),
            "exactly one of " + ", ".join(keys),
        )
    return given[0]


def _scenario(where: str, item: object) -> Scenario:
    d = _keys(where, item, _SCENARIO_KEYS)
    name = d.get("name")
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise InvalidValueError(
            f"invalid value for '{where}.name': {name!r} (allowed: 1-64 letters, digits, '_' or '-')",
            field=f"{where}.name",
            value=repr(name),
            allowed="1-64 letters, digits, '_' or '-'",
        )
    desc = d.get("description", "")
    if not isinstance(desc, str):
        raise FormatError(
            f"{where}.description: expected a string, got {desc!r}", f"{where}.description", repr(desc)
        )
    changes = [
        _change(f"{where}.change[{j}]", c) for j, c in enumerate(_list(f"{where}.change", d.get("change")))
    ]
    changes += [
        _hr(f"{where}.heart_rate[{j}]", c)
        for j, c in enumerate(_list(f"{where}.heart_rate", d.get("heart_rate")))
    ]
    shifts = [_shift(f"{where}.shift[{j}]", s) for j, s in enumerate(_list(f"{where}.shift", d.get("shift")))]
    if not changes and not shifts:
        raise FormatError(
            f"{where}: scenario {name!r} changes nothing (allowed: at least one change, shift or heart_rate)",
            where,
            name,
            "at least one [[scenario.change]], [[scenario.shift]] or [[scenario.heart_rate]]",
        )
    return Scenario(name, desc, tuple(changes), tuple(shifts))


def _change(where: str, item: object) -> Change:
    d = _keys(where, item, _CHANGE_KEYS)
    param = d.get("param")
    index = param_index()
    if not isinstance(param, str) or param not in index:
        raise unknown_name("parameter", str(param), index)
    spec = param_specs()[index[param]]
    kind = _one_of(where, d, ("value", "factor", "delta", "value_dyn"))
    tau, delay = _timing(where, d, need_tau=False)
    if kind == "factor":
        f = _real(f"{where}.factor", d[kind], 0.0, 100.0, "finite, 0 < factor <= 100", lo_open=True)
        return Change(param, "factor", f, tau, delay)
    if kind == "delta":
        span = spec.max - spec.min
        x = _real(f"{where}.delta", d[kind], -span, span, f"finite, |delta| <= {span:g} {spec.unit}")
        return Change(param, "delta", x, tau, delay)
    if kind == "value_dyn":
        if spec.unit != "mmHg*s/mL":
            raise InvalidValueError(
                f"invalid value for '{where}.value_dyn': {param!r} is not a resistance (allowed: value_dyn "
                "only for parameters in mmHg*s/mL)",
                field=f"{where}.value_dyn",
                value=param,
                allowed="a resistance parameter",
            )
        lo, hi = spec.min * DYN_PER_MMHG_S_ML, spec.max * DYN_PER_MMHG_S_ML
        x = _real(f"{where}.value_dyn", d[kind], lo, hi, f"finite, {lo:g} <= value_dyn <= {hi:g} dyn*s/cm^5")
        return Change(param, "absolute", dyn(x), tau, delay)
    x = _real(f"{where}.value", d[kind], spec.min, spec.max, spec.allowed())
    return Change(param, "absolute", x, tau, delay)


def _hr(where: str, item: object) -> Change:
    d = _keys(where, item, _HR_KEYS)
    kind = _one_of(where, d, ("factor", "bpm"))
    tau, delay = _timing(where, d, need_tau=False)
    t_c = param_specs()[param_index()["t_c"]]
    if kind == "factor":
        f = _real(f"{where}.factor", d[kind], 0.2, 5.0, "finite, 0.2 <= factor <= 5 (HR multiplier)")
        return Change("t_c", "factor", 1.0 / f, tau, delay)
    lo, hi = 60.0 / t_c.max, 60.0 / t_c.min
    bpm = _real(f"{where}.bpm", d[kind], lo, hi, f"finite, {lo:g} <= bpm <= {hi:g}")
    return Change("t_c", "absolute", 60.0 / bpm, tau, delay)


def _shift(where: str, item: object) -> Shift:
    d = _keys(where, item, _SHIFT_KEYS)
    ends = []
    for key in ("from", "to"):
        v = d.get(key)
        if v not in COMPARTMENTS:
            raise UnknownNameError(
                f"unknown compartment {v!r} for '{where}.{key}' (known: {', '.join(COMPARTMENTS)})",
                field=f"{where}.{key}",
                value=repr(v),
                allowed=", ".join(COMPARTMENTS),
            )
        ends.append(str(v))
    if ends[0] == ends[1]:
        raise InvalidValueError(
            f"invalid value for '{where}.to': {ends[1]!r} equals 'from' (allowed: a different compartment)",
            field=f"{where}.to",
            value=ends[1],
            allowed="a compartment other than 'from'",
        )
    if "volume_ml" not in d:
        raise FormatError(
            f"{where}: missing 'volume_ml' (allowed: 0 < volume_ml <= 5000 mL)",
            f"{where}.volume_ml",
            "",
            "0 < volume_ml <= 5000 mL",
        )
    vol = _real(
        f"{where}.volume_ml", d["volume_ml"], 0.0, 5000.0, "finite, 0 < volume_ml <= 5000 mL", lo_open=True
    )
    tau, delay = _timing(where, d, need_tau=True)
    return Shift(ends[0], ends[1], vol, tau, delay)


__all__ = [
    "DYN_PER_MMHG_S_ML",
    "TABLE2",
    "Change",
    "Interpretation",
    "Scenario",
    "Shift",
    "dyn",
    "from_dict",
    "load_toml",
    "select",
    "table2",
]
