"""
Step acceptance, damping and stopping rules of the structure solvers' Levenberg-Marquardt.

Shared by the sparse LM of ``structure._lm`` and the outer loop of its variable projection,
so that both label a result 'converged' only when a convergence test was really met at a
finite cost. The rules, and why:

* A step is accepted only when its cost is finite and not larger (``accept``): NaN and
  infinity compare False both ways, so a test written ``not cost_new > cost`` takes them.
* A small decrease proves convergence only when the step was barely damped
  (damping <= ``TRUSTED_DAMPING``): a heavily damped step is short whatever the distance
  to the minimum, so its small decrease proves nothing.
* When the damping is high (steps rejected one after another) or no step is accepted at
  all, the test is the Newton decrement: the decrease g^T H^-1 g the undamped Gauss-Newton
  model predicts (``negligible``: at most ``STALL_TOLERANCE`` of the cost). Met, the fit
  sits at the minimum to rounding (every step changes the cost by rounding only); not met,
  the fit has 'stalled' (a cliff such as a landmark crossing behind a camera, or a broken
  linearisation) and is not converged.
* A predicted decrease below the rounding of the cost (``rounding_floor``) is negligible:
  residuals r computed from pixels of magnitude |uv| carry rounding of about
  ``ROUNDING_ULPS`` ulps of |uv|, so |r|^2 is known only to 2 |r| |dr| + |dr|^2. A fit
  whose residuals are that small (data consistent to 1e-10 px) never meets a relative
  test otherwise.
"""

import math

import numpy as np

CONVERGED = 'converged'
MAX_ITERATIONS = 'max_iterations'
STALLED = 'stalled'
BEHIND_CAMERA = 'behind_camera'
NON_FINITE = 'non_finite'

INITIAL_DAMPING = 1e-4
MIN_DAMPING = 1e-10
MAX_REJECTIONS = 12
TRUSTED_DAMPING = 1e-2
STALL_TOLERANCE = 1e-9
# Cost (squared pixels over sigma^2, summed) below which the data are fitted exactly.
ZERO_COST = 1e-24
ROUNDING_ULPS = 64.0

REASONS = {
    MAX_ITERATIONS: 'the iteration limit was reached before the convergence test was met '
                    '(raise max_iterations, or check the poses and landmark identities)',
    STALLED: 'no step lowered the cost although the linear model predicted it should (a '
             "landmark at the edge of a camera's front, or degenerate geometry)",
    BEHIND_CAMERA: 'the start puts landmarks behind a camera',
    NON_FINITE: 'the cost or its linearisation became NaN or infinite',
}


def accept(cost_new: float, cost: float) -> bool:
    """Return whether a step to ``cost_new`` from ``cost`` is taken: finite and not larger."""
    return math.isfinite(cost_new) and cost_new <= cost


def raise_damping(damping: float) -> float:
    """Return the damping after a rejected step (or a failed factorisation)."""
    return damping * 10.0


def lower_damping(damping: float) -> float:
    """Return the damping after an accepted step."""
    return max(damping / 3.0, MIN_DAMPING)


def rounding_power(uv: np.ndarray, weight: np.ndarray) -> float:
    """
    Return |dr|_W^2, the rounding power of the whitened residuals of pixels ``uv``.

    ``weight``: per observation, the weight of its squared residual norm in the cost
    (0 for the rows left out).
    """
    ulp = ROUNDING_ULPS * np.finfo(float).eps * (np.abs(uv).max(axis=1) + 1.0)
    return float(np.sum(weight * 2.0 * np.square(ulp)))


def rounding_floor(cost: float, power: float) -> float:
    """Return the change of the cost ``cost`` that rounding alone can cause."""
    return 2.0 * math.sqrt(max(cost, 0.0) * power) + power


def negligible(predicted: float, cost: float, power: float = 0.0) -> bool:
    """Return whether an undamped step's predicted decrease shows the minimum is reached."""
    if not math.isfinite(cost):
        return False
    return cost < ZERO_COST or (
        math.isfinite(predicted)
        and predicted <= STALL_TOLERANCE * cost + rounding_floor(cost, power))


def after_accept(old: float, cost: float, damping_used: float, tolerance: float):
    """
    Return CONVERGED if an accepted step (at ``damping_used``) proves it, else None.

    No rounding floor here: on a large problem the worst-case floor exceeds the relative
    tolerance and would end the fit an iteration early; a fit whose decreases are all
    rounding meets ``negligible`` once a rejection has raised the damping.
    """
    if not math.isfinite(cost):
        return NON_FINITE
    if cost < ZERO_COST:
        return CONVERGED
    if old - cost <= tolerance * max(old, 1e-300) and damping_used <= TRUSTED_DAMPING:
        return CONVERGED
    return None


def damped_step(step, trial, cost: float, damping: float, tolerance: float) -> tuple:
    """
    Try steps at rising damping until one lowers the cost; return what it gave.

    ``step(damping)``: the increment, or None when its system is singular; ``trial(inc)``:
    (the candidate it leads to, its cost). Up to MAX_REJECTIONS tries, each failure
    raising the damping. Returns (candidate or None when none was accepted, its cost,
    the damping for the next iteration, ``after_accept``'s verdict or None).
    """
    for _ in range(MAX_REJECTIONS):
        found = step(damping)
        if found is None:
            damping = raise_damping(damping)
            continue
        candidate, cost_new = trial(found)
        if accept(cost_new, cost):
            verdict = after_accept(cost, cost_new, damping, tolerance)
            return candidate, cost_new, lower_damping(damping), verdict
        damping = raise_damping(damping)
    return None, cost, damping, None


def after_rejections(cost: float, predicted: float, power: float = 0.0) -> str:
    """
    Return the status when no step was accepted in an iteration.

    ``predicted``: the Newton decrement (-g . step of the undamped step, for cost
    r^T W r) at the current point; NaN when that step could not be solved. ``power``:
    ``rounding_power`` of the residuals.
    """
    if not math.isfinite(cost):
        return NON_FINITE
    return CONVERGED if negligible(predicted, cost, power) else STALLED


def final_status(status: str, cost: float) -> str:
    """Return ``status``; CONVERGED or MAX_ITERATIONS become NON_FINITE at a non-finite cost."""
    if math.isfinite(cost) or status not in (CONVERGED, MAX_ITERATIONS):
        return status
    return NON_FINITE
