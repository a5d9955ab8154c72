"""Test cohorts under the paper protocol's speed tuning: the `clinical` rule and the `paper` rule.

The paper's test patients are LVAD patients whose speed a clinician has optimised. Under the
`clinical` tuning (the default, docs/model.md assumption 23) a drawn patient is **eligible** when
some speed of the tuning grid (1800 rpm + k x grid_step) puts them inside the CO/MAP box with a
steady preload inside the clinical band (3-15 mmHg, the paper's reference [19]). Ineligible draws
are replaced by the next draws of the same random stream: the cohort is the first `n_patients`
eligible rows of `make_cohort(max_draws, seed, ...)`, whose first rows are those of any shorter draw
of the same seed, so the accepted patients do not depend on the machine, the thread count or how
the draws were batched. Among the speeds inside the box with preload in the band the tuning picks
the one closest to the target point (the box centre by default), refined by +/-grid_step/2 and /4
(rust/src/protocol.rs). Under the `paper` tuning (the printed rule) every draw is kept and tuned by
CO and MAP alone, whatever its preload.

Reasons a draw is rejected (`REASONS`): never inside the box at any grid speed; inside the box only
above the band; only below it; only outside it on both sides (the preload jumps across the band
between two grid speeds); parameters the core refuses; a tuning that failed.
"""

from __future__ import annotations

import math
import os
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lvadcore import _core, batch
from lvadcore.cohort import Cohort, make_cohort
from lvadcore.errors import IneligibleCohortError
from lvadcore.progress import grow
from lvadcore.protocol import Protocol

#: At most this many draws per requested patient before a clinical cohort gives up (the measured
#: acceptance rate of the default preset is about 0.6, docs/results).
MAX_DRAWS_PER_PATIENT = 100
NEVER_IN_BOX = "never in the box"
ONLY_ABOVE = "in the box only above the band"
ONLY_BELOW = "in the box only below the band"
ONLY_OUTSIDE = "in the box only outside the band"
INVALID = "invalid parameters"
TUNING_FAILED = "tuning failed"
REASONS = (NEVER_IN_BOX, ONLY_ABOVE, ONLY_BELOW, ONLY_OUTSIDE, INVALID, TUNING_FAILED)


def box_preloads(tuning: Mapping[str, Any], protocol: Protocol) -> NDArray[np.float64]:
    """The preloads (mmHg) at the tuning grid's speeds (1800 rpm + k x grid_step) whose CO and MAP lie
    inside the protocol's box: the starts a tuning that keeps the box can give the patient. The
    refinements around the chosen speed are left out, so the answer does not depend on which speed
    the tie-break chose."""
    c = np.asarray(tuning.get("candidates", np.empty((0, 4))), dtype=np.float64).reshape(-1, 4)
    k = (c[:, 0] - _core.SPEED_MIN_RPM) / protocol.grid_step
    on_grid = np.abs(k - np.round(k)) < 1e-6
    (co_lo, co_hi), (map_lo, map_hi) = protocol.co_range, protocol.map_range
    inside = (c[:, 1] >= co_lo) & (c[:, 1] <= co_hi) & (c[:, 2] >= map_lo) & (c[:, 2] <= map_hi)
    return c[on_grid & inside, 3]


def ineligibility(tuning: Mapping[str, Any], protocol: Protocol, band: tuple[float, float]) -> str | None:
    """Why a tuned patient is not eligible under the clinical rule with preload `band` (mmHg, edges
    in), or None when some grid speed inside the box starts them inside the band."""
    pre = box_preloads(tuning, protocol)
    lo, hi = band
    if pre.size == 0:
        return NEVER_IN_BOX
    if ((pre >= lo) & (pre <= hi)).any():
        return None
    if (pre > hi).all():
        return ONLY_ABOVE
    if (pre < lo).all():
        return ONLY_BELOW
    return ONLY_OUTSIDE


@dataclass(frozen=True)
class Screening:
    """What drawing a test cohort did: the rule, how many draws were examined, which were accepted
    (their indices in the seed's stream, in order) and which rejected, each with its reason."""

    tuning: str
    band: tuple[float, float] | None
    drawn: int
    draws: tuple[int, ...]
    rejected: tuple[tuple[int, str], ...] = ()
    details: Mapping[int, str] = field(default_factory=dict)

    @property
    def accepted(self) -> int:
        return len(self.draws)

    def counts(self) -> dict[str, int]:
        """Rejections per reason (every reason listed, zeros included)."""
        c = Counter(r for _, r in self.rejected)
        return {r: int(c.get(r, 0)) for r in REASONS}

    def acceptance(self) -> float:
        return self.accepted / self.drawn if self.drawn else math.nan

    def to_dict(self) -> dict[str, Any]:
        return {
            "tuning": self.tuning,
            "band": list(self.band) if self.band is not None else None,
            "rule": rule_text(self.tuning, self.band),
            "drawn": self.drawn,
            "accepted": self.accepted,
            "rejected": len(self.rejected),
            "rejections": self.counts(),
            "accepted_draws": list(self.draws),
            "rejected_draws": [
                {"draw": d, "reason": r, **({"detail": self.details[d]} if d in self.details else {})}
                for d, r in self.rejected
            ],
        }


def rule_text(tuning: str, band: tuple[float, float] | None) -> str:
    if tuning == "paper" or band is None:
        return "paper: every draw kept, tuned to the CO/MAP box alone"
    return (
        f"clinical: a draw is eligible when a tuning-grid speed puts it inside the CO/MAP box with preload "
        f"{band[0]:g}-{band[1]:g} mmHg; ineligible draws are replaced by the next draws of the same stream"
    )


def screen(
    n_patients: int,
    seed: int,
    protocol: Protocol,
    *,
    spread: float = 0.2,
    preset: str = "default",
    factor_shape: float = 1.0,
    threads: int | None = None,
    bar: Any = None,
    max_draws: int | None = None,
) -> tuple[Cohort, dict[int, dict[str, Any]], dict[int, str], Screening]:
    """Draw and tune a test cohort under `protocol` (kind "paper").

    Returns the cohort (patient ids 0..n-1, with the screening in its manifest under `clinical`), the
    tune result of each patient id, the patients whose tuning could not be had ({id: reason}, only
    under `paper`, where every draw is kept) and the `Screening`. Under `clinical` a cohort that finds
    fewer than `n_patients` eligible draws in `max_draws` (default `MAX_DRAWS_PER_PATIENT` x n) raises
    `IneligibleCohortError` naming the rule and the counts; nothing is written either way."""
    if protocol.tuning == "paper":
        cohort = make_cohort(n_patients, seed, spread, preset, factor_shape)
        invalid = cohort.invalid()
        failed = {p: f"invalid patient: {why}" for p, why in invalid.items()}
        pids = [p for p in range(cohort.n) if p not in invalid]
        tuned: dict[int, dict[str, Any]] = {}
        jobs = [protocol.tune_job(cohort.params(p)) for p in pids]
        grow(bar, len(jobs))
        for i, res, err in batch.stream(jobs, threads or 0, bar):
            if res is not None:
                tuned[pids[i]] = res
            else:
                failed[pids[i]] = f"speed tuning failed: {err}"
        return cohort, tuned, failed, Screening("paper", None, cohort.n, tuple(range(cohort.n)))
    limit = MAX_DRAWS_PER_PATIENT * n_patients if max_draws is None else int(max_draws)
    stream_cohort = make_cohort(max(limit, n_patients), seed, spread, preset, factor_shape)
    band = protocol.preload_band
    accepted: list[int] = []
    rejected: list[tuple[int, str]] = []
    details: dict[int, str] = {}
    tunings: dict[int, dict[str, Any]] = {}
    nxt = 0
    workers = max(1, threads or os.cpu_count() or 1)
    while len(accepted) < n_patients and nxt < limit:
        need = n_patients - len(accepted)
        # A batch a little larger than what is missing (the acceptance rate is about 0.6) and at
        # least one job per thread; the draws beyond the n-th eligible are discarded unexamined.
        k = min(limit - nxt, max(math.ceil(need * 1.7), workers))
        block = list(range(nxt, nxt + k))
        nxt += k
        outcome: dict[int, tuple[str | None, str]] = {}
        valid = []
        for d in block:
            try:
                _core.validate_params(stream_cohort.params(d))
                valid.append(d)
            except ValueError as e:
                outcome[d] = (INVALID, str(e))
        jobs = [protocol.tune_job(stream_cohort.params(d)) for d in valid]
        grow(bar, len(jobs))
        for i, res, err in batch.stream(jobs, threads or 0, bar):
            d = valid[i]
            if res is None:
                outcome[d] = (TUNING_FAILED, str(err))
            else:
                why = ineligibility(res, protocol, band)
                outcome[d] = (why, "")
                if why is None:
                    tunings[d] = res
        for d in block:
            if len(accepted) == n_patients:
                break
            why, detail = outcome[d]
            if why is None:
                accepted.append(d)
            else:
                rejected.append((d, why))
                if detail:
                    details[d] = detail
    # Examined: every draw up to the n-th eligible one (the rest of its batch is discarded unseen).
    drawn = accepted[-1] + 1 if len(accepted) == n_patients else nxt
    record = Screening("clinical", band, drawn, tuple(accepted), tuple(rejected), details)
    if len(accepted) < n_patients:
        counts = ", ".join(f"{r}: {c}" for r, c in record.counts().items() if c)
        raise IneligibleCohortError(
            f"invalid value for 'patients': only {len(accepted)} of {n_patients} requested patients are "
            f"eligible in {drawn} draws (allowed: at most {limit} draws; rule {rule_text('clinical', band)}; "
            f"rejected: {counts or 'none'})",
            field="patients",
            value=str(n_patients),
            allowed=f"a cohort with {n_patients} eligible draws in {limit}",
        )
    values = stream_cohort.values[list(accepted)]
    c = stream_cohort
    cohort = Cohort(values.copy(), c.seed, c.spread, c.preset, c.factor_shape, screening=record.to_dict())
    return cohort, {i: tunings[d] for i, d in enumerate(accepted)}, {}, record


__all__ = [
    "MAX_DRAWS_PER_PATIENT",
    "REASONS",
    "Screening",
    "box_preloads",
    "ineligibility",
    "rule_text",
    "screen",
]
