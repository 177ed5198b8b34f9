"""Defaults quoted in README (and, for the commissioning and the chunked errors, in
docs/) come from the code: each phrase is read back and compared.

A default changed in the code without the text (or the reverse) fails here, naming the
phrase.
"""

from __future__ import annotations

import inspect
import re
from pathlib import Path

import pytest

from pwmp.cli._args import ALARM_DEFAULTS
from pwmp.models.core.calibration import CalibrationConfig
from pwmp.models.fit import adequacy
from pwmp.models.fit.fitting import FitConfig
from pwmp.models.fit.merging import SegmentMergingFitter
from pwmp.models.fit.payload_range import MIN_TOOL_GAIN
from pwmp.models.fit.warmup import WARMUP_MIN_GAIN

README = (Path(__file__).resolve().parents[1] / "README.md").read_text()


def _merging_default(name: str):
    return inspect.signature(SegmentMergingFitter.__init__).parameters[name].default


def _auto_default(name: str):
    from pwmp.models.fit.autotune import AutoConfig

    return getattr(AutoConfig(), name)


FIT = FitConfig()
CAL = CalibrationConfig()

#: README phrase (a regex with one group per value) -> the code's values
QUOTED = [
    (r"Savitzky–Golay stencils, polyorder (\d+), whose half width h is by\s+default "
     r"chosen per recording \(`(derivative_auto)`\)",
     (FIT.polyorder, "derivative_auto" if FIT.derivative_auto else None)),
    (r"default moving mean over (\d+) samples, FA = ([\d.]+), r = (\d+)",
     (CAL.window, CAL.fa, CAL.r)),
    (r"cross-fitting, default (\d+) folds by trajectory", (CAL.folds,)),
    (r"≤ ([\d.]+)× that of its parts", (FIT.merge_ratio,)),
    (r"plus a (\d+)-term offset", (_merging_default("offset_terms"),)),
    (r"ρ₀ = ([\d.]+), growth ([\d.]+)", (FIT.rho0, FIT.growth)),
    (r"locally standardised terms \(≤ (\d+) terms\)", (FIT.max_terms,)),
    (r"fewer than (\d+) trajectories, fewer than (\d+) metric windows of calibration, "
     r"less than (\d+) s of motion",
     (adequacy.MIN_TRAJECTORIES_HOLDOUT, adequacy.MIN_CALIBRATION_WINDOWS,
      int(adequacy.MIN_FIT_SECONDS))),
    (r"labelled per ([\d.]+) s block", (FIT.block_s,)),
    (r"lowers the error of held-out blocks by ≥ (\d+) %", (round(100 * FIT.min_gain),)),
    (r"Each sample estimates (\d) payload direction by default", (FIT.payload_directions,)),
    (r"the tools are kept when they remove ≥ (\d+) % of the fit's cost",
     (round(100 * MIN_TOOL_GAIN),)),
    (r"with a URDF chooses between (\d) and (\d) by measured detection",
     tuple(_auto_default("directions"))),
    (r"identifies (by default|only when asked) a Coulomb friction growing",
     ("by default" if FIT.load_friction else "only when asked",)),
    (r"tracks (by default|only when asked) the drives' warm-up online with a "
     r"(\d+) s time constant, when that lowers the calibration trajectories' residual "
     r"by (\d+) % or more",
     ("by default" if FIT.warmup_tracking else "only when asked",
      int(FIT.warmup_time_constant_s), round(100 * WARMUP_MIN_GAIN))),
    (r"off-delay of ([\d.]+) s below ([\d.]+)·η, on-delay ([\d.]+) s",
     (ALARM_DEFAULTS.off_delay, ALARM_DEFAULTS.clear_ratio, ALARM_DEFAULTS.on_delay)),
]


@pytest.mark.parametrize("phrase,values", QUOTED, ids=[p for p, _ in QUOTED])
def test_readme_default_is_the_code_default(phrase, values):
    found = re.search(phrase, README.replace("\n  ", " "))
    assert found, f"README no longer quotes {phrase!r}: update this table with it"
    quoted = tuple(type(v)(g) for v, g in zip(values, found.groups()))
    assert quoted == tuple(values), f"README says {found.group(0)!r}, code has {values}"


def test_the_check_reads_the_right_mode():
    """The fit's default mode is the one README describes as the default, and the
    rigid-body library's the one README names for ``--urdf``."""
    from pwmp.models.fit.fitting import LIBRARY_CONTEXT_TERMS, LIBRARY_MODES

    flat = README.replace("\n  ", " ")
    assert f"The default `{FIT.fit_mode}` mode" in README
    assert f"with a URDF the default mode is `{LIBRARY_MODES['rigid_body']}`" in flat
    assert (f"(`--context-terms {LIBRARY_CONTEXT_TERMS['rigid_body']}`, the default "
            "with a URDF; `payload`: discrete contexts") in flat
    assert f"`{FIT.fit_context_terms}` refits every coefficient)" in flat
    assert FIT.shared_parameters and ("are one set of inertial parameters of every "
                                      "link, identified from all torques together "
                                      "(`--no-shared-parameters`: free per axis)") in flat


def _zoo_benchmark():
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import zoo_benchmark
    import zoo_robots

    return zoo_benchmark, zoo_robots


def _docs_quoted(zoo_args):
    """(file under docs/, phrase, the code's values) of the defaults the docs quote
    for the commissioning (docs/detection.md, docs/zoo.md), the chunked errors and the
    saved warm-up estimate (docs/agent.md);
    ``zoo_args``: zoo_benchmark.py's parsed defaults."""
    import pwmp.models.core.model as model_mod
    from pwmp.agent.persist import WARMUP_SAVE_PERIOD_S
    from pwmp.models.core import threshold
    from pwmp.models.core.calibration import NOISE_MIN_WINDOWS
    from pwmp.models.fit import payload_range
    from pwmp.models.core.warmup import WARMUP_TIME_CONSTANT_S

    _, zr = _zoo_benchmark()
    return [
        ("benchmarks.md", r"\(`pwmp\.models\.core\.model`, (\d+)\)",
         (model_mod.ERROR_CHUNK_ROWS,)),
        ("detection.md", r"A run too short for (\d+) complete windows in each half",
         (NOISE_MIN_WINDOWS,)),
        ("detection.md", r"seed\s+`SEEDS\[\"commission\"\]` = (\d+)",
         (zr.SEEDS["commission"],)),
        ("zoo.md", r"`SEEDS\[\"commission\"\]` = (\d+)", (zr.SEEDS["commission"],)),
        ("zoo.md", r"`--commission-max-rows` \(its cap, default ([\d.]+) M\)",
         (zoo_args.commission_max_rows / 1e6,)),
        ("agent.md", r"written about every (\d+) s while rows arrive, no more often\s+"
         r"\(`persist\.WARMUP_SAVE_PERIOD_S`\)", (int(WARMUP_SAVE_PERIOD_S),)),
        ("agent.md", r"f = exp\(−down/(\d+) s\)", (int(WARMUP_TIME_CONSTANT_S),)),
        ("detection.md", r"with (\d+) clusters above it\s+\(`RATE_CLUSTERS`\)",
         (threshold.RATE_CLUSTERS,)),
        ("detection.md", r"shape ξ clipped to ±([\d.]+)\)", (threshold.RATE_XI[1],)),
        ("detection.md", r"`CalibrationConfig\.rate_per_hour`\s+= ([\d.]+) per axis",
         (CalibrationConfig().rate_per_hour,)),
        ("detection.md", r"or with fewer than (\d+) clusters \(`RATE_MIN_CLUSTERS`\)",
         (threshold.RATE_MIN_CLUSTERS,)),
        ("detection.md", r"shorter than ([\d.]+) h of valid M\s+\(`RATE_MIN_HOURS`\)",
         (threshold.RATE_MIN_HOURS,)),
        ("detection.md", r"when no quantile has\s+(\d+) clusters the one with the most",
         (threshold.RATE_CLUSTERS,)),
        ("detection.md", r"\(`derivative_domain_pad`, default (\d+) %, as q's `DOMAIN_PAD`\)",
         (round(100 * FitConfig().derivative_domain_pad),)),
        ("modelling.md", r"`MIN_TOOL_GAIN` = (\d+) % of the one-direction fit's joint cost",
         (round(100 * payload_range.MIN_TOOL_GAIN),)),
        ("modelling.md", r"at most `MAX_TOOLS` = (\d+) tools", (payload_range.MAX_TOOLS,)),
    ]


def test_docs_defaults_are_the_code_defaults():
    import sys

    zb, _ = _zoo_benchmark()
    argv, sys.argv = sys.argv, ["zoo_benchmark.py"]
    try:
        parsed = zb.parse()
    finally:
        sys.argv = argv
    docs = Path(__file__).resolve().parents[1] / "docs"
    for name, phrase, values in _docs_quoted(parsed):
        text = (docs / name).read_text().replace("\n  ", " ")
        found = re.search(phrase, text)
        assert found, f"docs/{name} no longer quotes {phrase!r}: update this table"
        quoted = tuple(type(v)(g) for v, g in zip(values, found.groups()))
        assert quoted == tuple(values), f"docs/{name} says {found.group(0)!r}"
