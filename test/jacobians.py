"""Finite-difference checks of the camera models' projectors (shared by the lens tests)."""

import numpy as np
from uncal_localizer.core.rotations import exp_so3


def numeric_jacobian(projector, rotation: np.ndarray, translation: np.ndarray,
                     params: np.ndarray, h: float = 1e-6) -> tuple:
    """
    Return (predicted, analytic J^T, forward-difference J^T) of ``projector`` at a pose.

    Columns as the projectors': camera-centre shift, rotation (a left turn exp(phi)), then
    the model's parameters.
    """
    predicted, _, jac_t = projector(rotation, translation, params)
    numeric = np.empty_like(jac_t)
    for j in range(jac_t.shape[0]):
        step = np.zeros(jac_t.shape[0])
        step[j] = h
        turn = exp_so3(step[3:6])
        plus, _, _ = projector(turn @ rotation, turn @ translation + step[:3],
                               params + step[6:])
        numeric[j] = (plus - predicted) / h
    return predicted, jac_t, numeric
