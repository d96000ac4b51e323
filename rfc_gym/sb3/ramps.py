"""Values ramped over training samples: the shared arithmetic of the recipe's schedules
(:mod:`~rfc_gym.sb3.exploration`, :mod:`~rfc_gym.sb3.regularizer_schedule`,
:mod:`~rfc_gym.sb3.residual_scale_schedule`)."""

from __future__ import annotations

__all__ = ["check_window", "geometric_ramp", "linear_ramp"]


def check_window(owner: str, start: float, end: float, names: tuple[str, str]) -> tuple[float, float]:
    """``(start, end)`` as floats, or a ValueError naming ``owner`` and ``names`` unless
    0 <= start <= end (samples)."""
    if not (0 <= start <= end):
        raise ValueError(f"{owner}: need 0 <= {names[0]} <= {names[1]} (samples), got {start!r}, {end!r}.")
    return float(start), float(end)


def _fraction(samples: float, start: float, end: float) -> float:
    """0 until ``start``, 1 from ``end`` on, linear in between."""
    if samples <= start:
        return 0.0
    if samples >= end:
        return 1.0
    return (samples - start) / (end - start)


def linear_ramp(samples: float, start: float, end: float, a: float, b: float) -> float:
    """``a`` until ``start`` samples, ``b`` from ``end`` on, linear in between."""
    t = _fraction(samples, start, end)
    return b if t == 1.0 else a + t * (b - a)


def geometric_ramp(samples: float, start: float, end: float, a: float, b: float) -> float:
    """``a`` until ``start`` samples, ``b`` from ``end`` on, geometric in between (a, b > 0)."""
    t = _fraction(samples, start, end)
    return b if t == 1.0 else a * (b / a) ** t
