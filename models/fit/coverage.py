"""Coverage of a fit: the share of an axis' training rows its polynomials explain.

A row is explained when some polynomial predicts it within th (min_k |e| / median|y|
≤ th, the test of eq. 22 row by row); ``FitInfo.remaining`` counts the others. A set
that leaves much of its own training data unexplained watches little of it: on a real
cobot the default th left 50–67 % of the training rows of axes 2–5 unexplained (issue
12), and with th 1 the fit explained ≥ 98 %. The rule here:

- an axis whose explained share (``FitInfo.explained_share``) is below ``target`` is
  reported (fit summary, ``pwmp info``, its :class:`~pwmp.models.core.records.FitInfo`);
- :func:`next_th`: the axis is refitted with th × ``step``, stepwise, until its share
  reaches ``target``, th would pass ``max_th`` (a th that large no longer describes a
  precise model: eq. 22 then accepts errors of the size of the median torque) or
  ``max_steps`` refits are done;
- the refit that explains most is kept (ties: the smaller th); its th, the final th
  of the axis, is stored in the model's fit configuration (the one place
  a model stores th, :func:`~pwmp.models.core.records.fitted_th`), the steps tried in
  ``FitInfo.th_steps``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from pwmp.models.core.errors import PwmpError
from pwmp.models.core.records import FitInfo

#: default share of an axis' training rows the fit must explain
COVERAGE_TARGET = 0.95
#: factor th is multiplied by at each refit
TH_STEP = 1.5
#: largest th the rule may reach
MAX_TH = 1.5
#: most refits of one axis (0.3 × 1.5³ ≈ 1.0: the th that covered the real cobot)
MAX_STEPS = 3


def next_th(th: float, share: float | None, target: float, step: float = TH_STEP,
            max_th: float = MAX_TH) -> float | None:
    """The th of the next refit, or None when ``share`` reaches ``target`` (or the
    fit did not say) or th × step would exceed ``max_th``."""
    if share is None or share >= target or th * step > max_th * (1 + 1e-9):
        return None
    return th * step


@dataclass(frozen=True)
class CoverageRule:
    """Raise th of an axis whose fit explains less than ``target`` of its rows.

    ``target`` 0 switches the rule off (the axis is still reported).
    """

    target: float = COVERAGE_TARGET
    step: float = TH_STEP
    max_th: float = MAX_TH
    max_steps: int = MAX_STEPS

    def __post_init__(self):
        if not 0 <= self.target <= 1 or not self.step > 1 or not self.max_th > 0:
            raise PwmpError(f"coverage rule needs 0 <= target <= 1, step > 1, "
                            f"max_th > 0 (got {self.target}, {self.step}, "
                            f"{self.max_th})")

    def apply(self, th: float, result, refit):
        """Refit while :func:`next_th` says so.

        ``result`` is ``(polyset, y_ref, FitInfo)`` of the fit at ``th``;
        ``refit(th)`` returns the same for another th. Returns the final result, its
        FitInfo carrying ``coverage_target`` and ``th_steps`` (every th tried with
        the share it explained), and the final th.
        """
        steps = [(float(th), result[2].explained_share)]
        best_share, th_now = steps[0][1], th
        while self.target > 0 and len(steps) <= self.max_steps:
            th_now = next_th(th_now, steps[-1][1], self.target, self.step,
                             self.max_th)
            if th_now is None:
                break
            candidate = refit(th_now)
            steps.append((float(th_now), candidate[2].explained_share))
            share = steps[-1][1]
            if share is not None and (best_share is None or share > best_share):
                result, th, best_share = candidate, th_now, share  # best covering
        ps, y_ref, info = result
        info = replace(info, coverage_target=self.target,
                       th_steps=tuple((t, s) for t, s in steps) if len(steps) > 1
                       else ())
        return (ps, y_ref, info), th


def under_covered(info: FitInfo, target: float | None = None) -> bool:
    """Whether an axis explains less than ``target`` (default: the target it was
    fitted with, else :data:`COVERAGE_TARGET`) of its training rows."""
    share = info.explained_share
    if target is None:
        target = info.coverage_target or COVERAGE_TARGET
    return share is not None and share < target


def coverage_warning(axis: int, info: FitInfo, th: float | None) -> str | None:
    """The loud line for an under-covered axis, or None."""
    share = info.explained_share
    if not under_covered(info) or share is None:
        return None
    target = info.coverage_target or COVERAGE_TARGET
    tried = (" after raising th " + " -> ".join(f"{t:g}" for t, _ in info.th_steps)
             if info.th_steps else "")
    return (f"axis {axis} explains only {100 * share:.1f} % of its training rows "
            f"(target {100 * target:g} %) at th {th if th is not None else '?'}"
            f"{tried}: the rest is not watched; give this axis a larger th or more "
            "varied training data")


def settle_axis(result, axis: int, Xn, y, groups, library, cfg, refit):
    """What the fit of one axis ends with (issue 12): the polynomial set consolidated
    (:mod:`pwmp.models.fit.consolidate`, when ``cfg.consolidate``), then the coverage
    rule of ``cfg.coverage_target`` (:class:`CoverageRule`), every refit consolidated
    too. ``result`` and ``refit(th)`` as :meth:`CoverageRule.apply`; ``cfg`` a
    :class:`~pwmp.models.fit.fitting.FitConfig`. Returns the result and its th."""
    from pwmp.models.fit.consolidate import consolidate_result

    def settled(res, th):
        return consolidate_result(res, Xn, y, groups, library, cfg, th) \
            if cfg.consolidate else res

    th = cfg.th_of(axis)
    rule = CoverageRule(target=cfg.coverage_target)
    return rule.apply(th, settled(result, th), lambda t: settled(refit(t), t))
