"""Learning-rate schedules: the factor on a base rate at one step.

The factor is a function of the step alone, so a run resumed from a checkpoint steps with the same
rates as an uninterrupted one.
"""

import math

LR_SCHEDULES = ("constant", "linear", "cosine")


def lr_factor(schedule: str, iteration: int, iterations: int) -> float:
    """The factor at `iteration` of `iterations`: 1 ("constant"); 1 - iteration / iterations ("linear");
    (1 + cos(pi * iteration / iterations)) / 2 ("cosine"). Both decays reach 0 at the end, so the
    last steps settle into a minimum instead of hovering about it at the full step size."""
    if schedule not in LR_SCHEDULES:
        raise ValueError(f"lr_schedule must be one of {LR_SCHEDULES}, got {schedule!r}")
    u = iteration / max(iterations, 1)
    if schedule == "linear":
        return 1.0 - u
    if schedule == "cosine":
        return 0.5 * (1.0 + math.cos(math.pi * u))
    return 1.0
