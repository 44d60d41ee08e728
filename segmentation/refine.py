"""Mask probabilities refined by the image they were predicted on: the guided filter of He, Sun and Tang
("Guided Image Filtering", ECCV 2010; TPAMI 35(6), 2013), with the colour image as the guide.

A mask model predicts its masks at a quarter of its input size (80x80 prototypes for a 320 input), so an
upsampled mask's edge is a smooth ramp that ignores the image's edges. The guided filter fits, in every
(2r+1)² window w_k, the mask probability p as a linear function of the guide's colour I:

    q_i = a_kᵀ I_i + b_k,   a_k = (Σ_k + ε U)⁻¹ (mean_k(I p) − μ_k mean_k(p)),   b_k = mean_k(p) − a_kᵀ μ_k

(μ_k, Σ_k: the mean and covariance of I over w_k; eq. 14-15 of the TPAMI paper, the colour guide), and
averages the coefficients of the windows covering each pixel: q_i = mean(a)ᵀ I_i + mean(b). Where the colour
is flat the output is the smoothed input; where it has an edge, the mask's edge moves onto it. The guide's
statistics (μ, (Σ + εU)⁻¹) depend on the image only and are computed once an image (``ImageGuide``); each
mask then costs two 4-channel box filters over its box (the window means of p and I p, then of a and b) and
three compiled passes between them.
"""
from __future__ import annotations

import cv2
import numpy as np

from segmentation import kernels

GUIDE_RADIUS = 3
"""Window radius r (pixels of the image the masks are predicted on)."""
GUIDE_EPS = 1e-3
"""Regularisation ε of the window's colour covariance (colours in [0, 1]): edges weaker than about √ε in
colour leave the mask's own edge. Radius and ε were chosen on the choosing scenes (random-room:70001-70006,
random:7001-7004; README, segmentation): mIoU with mask averaging rose 0.906 -> 0.918 and 0.946 -> 0.959,
flat over r 2-6 and ε 1e-4 to 1e-2."""


def box_mean(x: np.ndarray, r: int) -> np.ndarray:
    """Mean over the (2r+1)² window around each pixel of (H, W[, C]) ``x``, the border reflected."""
    return cv2.boxFilter(x, -1, (2 * r + 1, 2 * r + 1), borderType=cv2.BORDER_REFLECT)


def inverse_symmetric_3x3(s: list[np.ndarray]) -> list[np.ndarray]:
    """Inverses of symmetric 3x3 matrices given by their 6 entries, each an array, in the order xx, xy, xz, yy,
    yz, zz; the same order out (adjugate over determinant)."""
    xx, xy, xz, yy, yz, zz = s
    c_xx, c_xy, c_xz = yy * zz - yz * yz, xz * yz - xy * zz, xy * yz - xz * yy
    c_yy, c_yz, c_zz = xx * zz - xz * xz, xy * xz - xx * yz, xx * yy - xy * xy
    inv_det = 1.0 / (xx * c_xx + xy * c_xy + xz * c_xz)
    return [c * inv_det for c in (c_xx, c_xy, c_xz, c_yy, c_yz, c_zz)]


_PAIRS = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


class ImageGuide:
    """The guide's statistics over one H×W×3 uint8 RGB image: its colours I in [0, 1], their window means μ and
    the inverses of the regularised window covariances (Σ + εU)⁻¹, kept as one (12, H, W) float32 array of
    planes (``planes``: I's 3, μ's 3, the inverses' 6 entries xx, xy, xz, yy, yz, zz), for ``filter`` to refine
    any number of masks of that image."""

    def __init__(self, rgb: np.ndarray, radius: int = GUIDE_RADIUS, eps: float = GUIDE_EPS) -> None:
        self.radius = radius
        image = np.asarray(rgb, dtype=np.float32) * np.float32(1 / 255)
        colour = [np.ascontiguousarray(image[..., c]) for c in range(3)]
        mean = [box_mean(c, radius) for c in colour]
        cov = [box_mean(colour[i] * colour[j], radius) - mean[i] * mean[j] for i, j in _PAIRS]
        for d in (0, 3, 5):
            cov[d] += np.float32(eps)
        self.planes = np.stack(colour + mean + inverse_symmetric_3x3(cov))

    @property
    def margin(self) -> int:
        """How far (pixels) beyond a region the input must reach for ``filter`` to be exact inside it."""
        return 2 * self.radius

    def filter(self, p: np.ndarray, rows: slice, cols: slice) -> np.ndarray:
        """The guided filter's output q over the image region ``rows`` x ``cols``, for the input ``p`` (float32)
        given over that region. q is exact at pixels ``margin`` or more inside the region or at the image's
        border (the region's other edges reflect p, as the image's do). Two 4-channel box filters (the window
        means of p and I p, then of a and b) with the pixel steps between them compiled
        (``segmentation.kernels``; the same float32 operations as the arrays', in their order)."""
        r, at = self.radius, (rows.start or 0, cols.start or 0)
        means = box_mean(kernels.guide_products(np.ascontiguousarray(p, dtype=np.float32), self.planes, *at), r)
        return kernels.guided_output(box_mean(kernels.guide_coefficients(means, self.planes, *at), r),
                                     self.planes, *at)
