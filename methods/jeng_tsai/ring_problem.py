"""The rim ring in the refinement: its points seen directly, an extra residual block beside the boards'."""

from __future__ import annotations

import numpy as np

from .ring import ring_pixels


class RingResiduals:
    """The rim ring's pixel residuals, seen directly: an extra block of the boards' reprojection problem.

    Not the paper's (its second stage uses the boards alone): the ring's
    points pin the camera's pose relative to the mirror, which the boards see
    only through the reflection (where a tilt of the camera trades against
    the principal point). Rows ``(2K,)``: the ring's points (pixels, the
    boards' weight), after the boards' corners
    (:class:`~omnibench.methods.lsq.ReprojectionProblem`, ``extra``); they
    depend on the intrinsics only, and their Jacobian is by central
    differences.
    """

    def __init__(self, model, ring):
        self.model = model
        self.ring = ring

    def residuals(self, params) -> np.ndarray:
        """The ring's pixel residuals ``(2K,)`` (projected minus observed) at model parameters ``params (14,)``."""
        return (ring_pixels(self.model, params, self.ring.object_points) - self.ring.image_points).ravel()

    def jacobian(self, params, free) -> np.ndarray:
        """``d residuals / d params[free]`` ``(2K, free.sum())``."""
        J = np.zeros((2 * len(self.ring), int(np.sum(free))))
        for k, j in enumerate(np.flatnonzero(free)):
            h = 1e-6 * max(abs(params[j]), 1e-3)
            lo, hi = params.copy(), params.copy()
            lo[j] -= h
            hi[j] += h
            J[:, k] = (self.residuals(hi) - self.residuals(lo)) / (2 * h)
        return J


__all__ = ["RingResiduals"]
