"""Tactile images: 19 electrode changes -> a 20 x 20 grayscale image (Chapter 3.3.2).

The electrodes sit at the unrolled 2-D layout of the BioTac GUI (docs/sources.md, BioTac
1.2); their values are interpolated with a triangle-based cubic (Clough-Tocher) interpolant,
the counterpart of MATLAB's griddata 'cubic', onto a 20 x 20 grid of pixel centres spanning the
layout's bounding box. Pixels outside the electrodes' convex hull are 0 (about 150 of the 400
fall inside). Because that interpolant is linear in the values for fixed positions, the whole
map is one (400, 19) matrix, computed once by interpolating the 19 unit vectors; an image is then
one matrix product, so a real-time loop (or 128,000 frames) costs almost nothing.

Library code: numpy at run time, scipy only to build the matrix; no engine, no simulator.
"""

from __future__ import annotations

import numpy as np

# Unrolled layout (mm): X lateral, Y from the tip toward the base (docs/sources.md, BioTac 1).
LAYOUT_XY = np.array([
    [6.45, 7.58], [3.65, 11.28], [3.65, 14.78], [6.45, 16.58], [3.65, 19.08], [6.45, 21.98],
    [0.00, 4.38], [1.95, 6.38], [-1.95, 6.38], [0.00, 8.38], [-6.45, 7.58], [-3.65, 11.28],
    [-3.65, 14.78], [-6.45, 16.58], [-3.65, 19.08], [-6.45, 21.98], [0.00, 11.38],
    [0.00, 18.38], [0.00, 22.18],
])
SIZE = 20
GRADIENT_TOL = 1e-12
N_ELECTRODES = len(LAYOUT_XY)


def check_electrodes(values: np.ndarray, what: str = "electrode values",
                     single: bool = False) -> np.ndarray:
    """``values`` as an array of shape (..., 19) ((19,) when ``single``) of finite numbers, or a
    ValueError that says what was expected and what came. The library's entry points call it:
    a NaN or a missing electrode would otherwise pass silently into images and forces."""
    v = np.asarray(values)
    expected = "(19,)" if single else "(..., 19)"
    if v.ndim == 0 or v.shape[-1] != N_ELECTRODES or (single and v.ndim != 1):
        raise ValueError(f"{what}: expected shape {expected}, one value per BioTac electrode "
                         f"(19), got shape {v.shape}")
    if not (np.issubdtype(v.dtype, np.number) or v.dtype == bool):
        raise ValueError(f"{what}: expected numbers, got dtype {v.dtype}")
    if np.issubdtype(v.dtype, np.inexact):
        finite = np.isfinite(v)
        if not finite.all():
            bad = np.argwhere(~finite)
            raise ValueError(f"{what}: {len(bad)} of {v.size} values are NaN or infinite (first "
                             f"at index {tuple(int(i) for i in bad[0])}); expected finite "
                             f"electrode values")
    return v


def pixel_centres(size: int = SIZE) -> tuple[np.ndarray, np.ndarray]:
    """(X, Y) of the pixel centres, each (size, size): rows run along Y (tip at the top)."""
    lo, hi = LAYOUT_XY.min(axis=0), LAYOUT_XY.max(axis=0)
    xs = np.linspace(lo[0], hi[0], size)
    ys = np.linspace(lo[1], hi[1], size)
    gx, gy = np.meshgrid(xs, ys)
    return gx, gy


def interpolation_matrix(size: int = SIZE) -> np.ndarray:
    """The (size*size, 19) matrix W with image = W @ values (0 outside the convex hull)."""
    from scipy.interpolate import CloughTocher2DInterpolator

    gx, gy = pixel_centres(size)
    eye = np.eye(len(LAYOUT_XY))
    interp = CloughTocher2DInterpolator(LAYOUT_XY, eye, fill_value=0.0, tol=GRADIENT_TOL,
                                        maxiter=10_000)
    return interp(gx.ravel(), gy.ravel()).reshape(size * size, len(LAYOUT_XY))


class TactileImager:
    """Makes tactile images from electrode changes (baseline already subtracted)."""

    def __init__(self, size: int = SIZE):
        self.size = size
        self.matrix = interpolation_matrix(size)
        self.inside = np.abs(self.matrix).sum(axis=1) > 0
        self._mt32 = np.ascontiguousarray(self.matrix.T, dtype=np.float32)

    def __call__(self, changes: np.ndarray) -> np.ndarray:
        """(..., 19) electrode changes -> (..., size, size) float32 images (one matmul, in
        float32: the 19-term sums keep a relative error near 1e-7)."""
        v = np.asarray(check_electrodes(changes, "TactileImager input"), dtype=np.float32)
        flat = v.reshape(-1, v.shape[-1]) @ self._mt32
        return flat.reshape(*v.shape[:-1], self.size, self.size)
