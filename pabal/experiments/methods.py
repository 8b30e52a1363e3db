"""The methods of Table 3, how each drives, and the paper's numbers to set ours beside.

SDSAC is the policy trained with r_safe, its mean action corrected by the safety shield at a
given lambda; "DSAC with/without safety evaluation" are the two trained policies unshielded;
gap acceptance is the rule-based baseline the paper's introduction names.

The SDSAC rows use the shield with a look-ahead of `SHIELD_LOOKAHEAD` (docs/shield.md,
"Look-ahead"), chosen on validation scenes; `sdsac-0.5-onestep` is the paper's literal
one-step barrier at its headline lambda.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

PolicyVariant = Literal["safe", "nosafe"]


@dataclass(frozen=True)
class Method:
    name: str
    label: str
    policy: PolicyVariant | None  # which trained policy drives; None: the rule-based baseline
    lam: float | None = None  # the shield's lambda; None: unshielded
    lookahead: tuple[float, ...] = ()  # the shield's look-ahead times (s); (): the paper's


@dataclass(frozen=True)
class PaperRow:
    """Table 3 of the paper (10,000 trials each): rates in percent, collisions per 1e6 km."""

    success: float
    collision: float
    collisions_per_mkm: float
    timeout: float


SHIELD_LAMBDAS = (0.1, 0.3, 0.5, 0.9)
# Look-ahead of the SDSAC rows' shield (s after the next step), chosen on validation scenes.
SHIELD_LOOKAHEAD = (0.3,)
METHODS: tuple[Method, ...] = (
    *(
        Method(f"sdsac-{lam}", f"SDSAC, λ = {lam}", "safe", lam, SHIELD_LOOKAHEAD)
        for lam in SHIELD_LAMBDAS
    ),
    Method("sdsac-0.5-onestep", "SDSAC, λ = 0.5, one-step barrier (the paper's)", "safe", 0.5),
    Method("dsac-safe", "DSAC with safety evaluation", "safe"),
    Method("dsac-nosafe", "DSAC without safety evaluation", "nosafe"),
    Method("gap-acceptance", "Gap acceptance (rule-based)", None),
)
BY_NAME = {m.name: m for m in METHODS}

PAPER_TABLE_3: dict[str, PaperRow] = {
    "sdsac-0.1": PaperRow(92.82, 0.11, 3.1, 7.07),
    "sdsac-0.3": PaperRow(93.79, 0.28, 9.3, 5.93),
    "sdsac-0.5": PaperRow(94.58, 0.47, 15.7, 4.95),
    "sdsac-0.5-onestep": PaperRow(94.58, 0.47, 15.7, 4.95),
    "sdsac-0.9": PaperRow(94.42, 0.87, 29.2, 4.71),
    "dsac-safe": PaperRow(86.65, 11.03, 318.4, 2.32),
    "dsac-nosafe": PaperRow(75.19, 22.38, 629.8, 2.43),
}
