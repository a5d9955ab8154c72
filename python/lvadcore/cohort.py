"""Virtual patient cohorts: every Table I parameter of a preset scaled by an independent U(1-s, 1+s).

Sampling, fixed so that a seed gives the same cohort on every run and platform:

    rng = numpy.random.default_rng(seed)                      # PCG64
    F = rng.uniform(1 - spread, 1 + spread, size=(n, 43))     # one call, filled row by row:
                                                              # patient 0 first, and within a patient
                                                              # the parameters by Table I number 1..43
    value[i, p] = preset_value[p] * F[i, k(p)]                # k(p) = Table I number - 1

With `factor_shape` a != 1 the factors come from a Beta(a, a) distribution stretched over the same
range instead (`F = 1 - spread + 2 spread B`, `B = rng.beta(a, a, size=(n, 43))`): the paper states the
range of the factors, not their distribution (docs/model.md, assumption 22). a = 1 is the uniform and
draws exactly the cohorts above; a > 1 concentrates the factors nearer the nominal values (SD of a
factor spread / sqrt(2a + 1)), a < 1 nearer the ends.

Parameters outside Table I (R_sa, R_pa, P_thor, septum, pericardium, pump) keep the preset's value.
A sampled patient may fail the core's checks (e.g. a cycle too short for systole); it stays in the
cohort and its runs are recorded as failed with the reason, so the ids of the others never shift.
Test cohorts of the paper protocol under its default `clinical` tuning are the eligible draws of the
same stream instead (`lvadcore.screening`), recorded in the manifest's `screening`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from lvadcore import _core
from lvadcore._spec import as_real, param_specs, preset_names, unknown_name
from lvadcore.errors import InvalidValueError, ShapeError

if TYPE_CHECKING:
    import pandas as pd

#: Beyond this the factors are all but the nominal values (SD of a factor below spread / 44).
MAX_FACTOR_SHAPE = 1000.0
SAMPLING = (
    "numpy.random.default_rng(seed).uniform(1 - spread, 1 + spread, size=(n_patients, n_table1)), "
    "row = patient, column = Table I number - 1; value = preset value x factor"
)
SAMPLING_BETA = (
    "1 - spread + 2 spread x numpy.random.default_rng(seed).beta(a, a, size=(n_patients, n_table1)), "
    "a = factor_shape; row = patient, column = Table I number - 1; value = preset value x factor"
)


def table1_names() -> tuple[str, ...]:
    """The Table I parameters in Table I order (the column order of the sampling)."""
    specs = sorted((s for s in param_specs() if s.table1 > 0), key=lambda s: s.table1)
    return tuple(s.name for s in specs)


@dataclass(frozen=True, eq=False)
class Cohort:
    """Patients (rows, in canonical parameter order) with the settings that drew them.

    `values` is (n_patients, n_params); patient ids are the row numbers 0..n-1. `seed` is None for a
    cohort built from explicit values. `screening` is the record of a test cohort drawn under the
    clinical tuning (`lvadcore.screening`: which draws of the seed's stream were accepted), None for
    a plain draw.
    """

    values: NDArray[np.float64]
    seed: int | None
    spread: float
    preset: str
    factor_shape: float = 1.0
    screening: Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        n = len(param_specs())
        if self.values.ndim != 2 or self.values.shape[1] != n:
            raise ShapeError(
                f"wrong shape for 'values': {self.values.shape} (allowed: (n_patients, {n}))",
                field="values",
                value=str(self.values.shape),
                allowed=f"(n_patients, {n})",
            )
        self.values.setflags(write=False)

    @property
    def n(self) -> int:
        return int(self.values.shape[0])

    @property
    def patients(self) -> pd.DataFrame:
        """patient_id and every parameter value, one row per patient."""
        import pandas as pd

        names = [s.name for s in param_specs()]
        df = pd.DataFrame(self.values, columns=names)
        df.insert(0, "patient_id", np.arange(self.n, dtype=np.int64))
        return df

    def params(self, patient_id: int) -> list[float]:
        return [float(x) for x in self.values[patient_id]]

    def base(self, patient_id: int) -> dict[str, float]:
        """{name: value} of one patient."""
        return {s.name: float(x) for s, x in zip(param_specs(), self.values[patient_id], strict=True)}

    def invalid(self) -> dict[int, str]:
        """Patients the core refuses, {patient_id: reason}."""
        out: dict[int, str] = {}
        for i in range(self.n):
            try:
                _core.validate_params(self.params(i))
            except ValueError as e:
                out[i] = str(e)
        return out

    def manifest(self) -> dict[str, Any]:
        # "factor_shape" is recorded only when it is not the uniform, so that datasets written before
        # it existed still resume under the same command.
        shape = {} if self.factor_shape == 1.0 else {"factor_shape": self.factor_shape}
        return {
            "seed": self.seed,
            "spread": self.spread,
            "preset": self.preset,
            # The preset's values as built (they can differ from the Table I nominals).
            "preset_values": [float(x) for x in _core.preset_values(self.preset)],
            "n_patients": self.n,
            "sampling": SAMPLING if self.factor_shape == 1.0 else SAMPLING_BETA,
            **shape,
            "table1_order": list(table1_names()),
            **({"screening": dict(self.screening)} if self.screening is not None else {}),
        }

    @classmethod
    def from_values(
        cls, values: Sequence[Sequence[float]] | NDArray[np.float64], preset: str = "default"
    ) -> Cohort:
        """A cohort of explicit parameter vectors (canonical order), e.g. to add a special patient."""
        return cls(np.array(values, dtype=np.float64), None, 0.0, preset)


def make_cohort(
    n_patients: int, seed: int, spread: float = 0.2, preset: str = "default", factor_shape: float = 1.0
) -> Cohort:
    """`n_patients` patients drawn as the module doc describes (`factor_shape` 1: the uniform)."""
    if isinstance(n_patients, bool) or not isinstance(n_patients, int | np.integer) or n_patients < 1:
        raise InvalidValueError(
            f"invalid value for 'patients': {n_patients!r} (allowed: an integer >= 1)",
            field="patients",
            value=repr(n_patients),
            allowed="an integer >= 1",
        )
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise InvalidValueError(
            f"invalid value for 'seed': {seed!r} (allowed: an integer >= 0)",
            field="seed",
            value=repr(seed),
            allowed="an integer >= 0",
        )
    s = as_real("spread", spread, "finite, 0 <= spread < 1")
    if not 0.0 <= s < 1.0:
        raise InvalidValueError(
            f"invalid value for 'spread': {s:g} (allowed: finite, 0 <= spread < 1)",
            "spread",
            f"{s:g}",
            "0 <= spread < 1",
        )
    shape_allowed = f"finite, 0 < factor_shape <= {MAX_FACTOR_SHAPE:g}; 1 = uniform"
    a = as_real("factor_shape", factor_shape, shape_allowed)
    if not 0.0 < a <= MAX_FACTOR_SHAPE:
        raise InvalidValueError(
            f"invalid value for 'factor_shape': {a:g} (allowed: {shape_allowed})",
            "factor_shape",
            f"{a:g}",
            shape_allowed,
        )
    if preset not in preset_names():
        raise unknown_name("preset", preset, preset_names())
    base = np.array(_core.preset_values(preset), dtype=np.float64)
    names = [p.name for p in param_specs()]
    cols = [names.index(n) for n in table1_names()]
    rng = np.random.default_rng(int(seed))
    size = (int(n_patients), len(cols))
    if a == 1.0:
        factors = rng.uniform(1.0 - s, 1.0 + s, size=size)
    else:
        factors = 1.0 - s + 2.0 * s * rng.beta(a, a, size=size)
    values = np.tile(base, (int(n_patients), 1))
    values[:, cols] = base[cols] * factors
    return Cohort(values, int(seed), s, preset, a)


def check_disjoint(train: Cohort, test: Cohort) -> None:
    """Refuse cohorts drawn from the same seed or sharing an identical parameter vector."""
    if train.seed is not None and train.seed == test.seed:
        raise InvalidValueError(
            f"invalid value for 'seed': {test.seed} is the seed of the other cohort "
            "(allowed: a different seed)",
            field="seed",
            value=str(test.seed),
            allowed=f"!= {train.seed}",
        )
    if train.values.shape[1] != test.values.shape[1]:
        raise ShapeError("cohorts have different parameter counts", "values", str(test.values.shape))
    seen = {row.tobytes(): i for i, row in enumerate(train.values)}
    for j, row in enumerate(test.values):
        if row.tobytes() in seen:
            raise InvalidValueError(
                f"invalid value for 'patients': test patient {j} equals training patient "
                f"{seen[row.tobytes()]} (allowed: disjoint cohorts)",
                field="patients",
                value=str(j),
                allowed="no identical parameter vector",
            )


__all__ = [
    "MAX_FACTOR_SHAPE",
    "SAMPLING",
    "SAMPLING_BETA",
    "Cohort",
    "check_disjoint",
    "make_cohort",
    "table1_names",
]
