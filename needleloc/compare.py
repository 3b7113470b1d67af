"""Comparison filters of thesis Fig. 8: Frangi vesselness, variance map, fixed threshold.

The thesis (chapter IV, Fig. 8) contrasts its Gabor line filter with the
three classic ways of enhancing a needle in a B-mode image: Frangi's
vesselness filter (Fig. 8c, "alpha = 0.5 and beta = 15"), variance mapping
(Fig. 8d, Draper et al.) and a fixed grey-level threshold (Fig. 8e-f,
T = 128 and 180). They are here so the teaching notebooks can show why those
methods also enhance reverberations and bright layers; they are not part of
the localizer.

All functions take a 2-D image indexed ``img[y, x]``. Integer, bool and
colour input goes through :func:`needleloc.io.as_gray_u8` (grey levels
0..255); a 2-D float array is used as given, its values taken to be on the
same 0..255 grey scale (this matters for Frangi's ``beta``, which is in grey
levels).
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy import ndimage as ndi

from needleloc.io import as_gray_u8

__all__ = ["frangi", "hessian_matrix", "hessian_eigenvalues", "variance_map", "fixed_threshold"]


def _as_float_image(image, name: str = "image") -> np.ndarray:
    a = np.asarray(image) if image is not None else None
    if a is not None and a.dtype.kind == "f" and a.ndim == 2:
        if a.size == 0:
            raise ValueError(f"{name}: is empty (shape {a.shape})")
        if not np.isfinite(a).all():
            raise ValueError(f"{name}: contains NaN or inf values")
        return np.ascontiguousarray(a, dtype=np.float64)
    return as_gray_u8(image, name=name).astype(np.float64)


def _derivative_kernel(sigma: float, order: int, truncate: float = 4.0) -> np.ndarray:
    """Sampled Gaussian derivative kernel (correlation weights), corrected to be exact on quadratics.

    The plain sampled kernels (``scipy.ndimage.gaussian_filter`` with ``order``)
    do not sum exactly to 0 nor have exactly unit moments after truncation, so
    a flat image would get a small non-zero Hessian (about 1e-4 of its grey
    level). Here: order 0 sums to 1; order 1 is ``t phi`` scaled so that
    ``sum w t = 1``; order 2 is ``(t^2 - m2) phi`` (``m2 = sum t^2 phi``, so it
    sums to 0) scaled so that ``sum w t^2 = 2``. Correlating with them gives
    the exact derivatives of any quadratic and 0 on a constant.
    """
    r = max(1, int(truncate * sigma + 0.5))
    t = np.arange(-r, r + 1, dtype=float)
    phi = np.exp(-0.5 * (t / sigma) ** 2)
    phi /= phi.sum()
    if order == 0:
        return phi
    if order == 1:
        w = t * phi
        return w / np.sum(w * t)
    if order == 2:
        w = (t * t - np.sum(t * t * phi)) * phi
        return w * (2.0 / np.sum(w * t * t))
    raise ValueError(f"order must be 0, 1 or 2, got {order!r}")


def hessian_matrix(image, sigma: float, *, mode: str = "reflect"):
    """Scale-normalized Hessian of an image at one Gaussian scale.

    Separable Gaussian derivative filters of standard deviation ``sigma`` (px,
    kernel truncated at 4 sigma, borders by ``mode`` of ``scipy.ndimage``;
    kernels corrected to be exact on quadratics and 0 on a constant, see
    ``_derivative_kernel``), multiplied by ``sigma**2`` (Lindeberg's scale
    normalization, as in Frangi et al. 1998 and scikit-image). ``x`` is the
    column, ``y`` the row (conventions C1).

    Parameters
    ----------
    image : array_like
        2-D image (see the module docstring for the grey scale).
    sigma : float
        Gaussian scale in px (> 0).
    mode : str, optional
        Border handling (default "reflect").

    Returns
    -------
    hxx, hxy, hyy : numpy.ndarray
        float64 ``sigma^2 d2I/dx2``, ``sigma^2 d2I/dxdy``, ``sigma^2 d2I/dy2``.
    """
    if not sigma > 0:
        raise ValueError(f"sigma must be > 0 px, got {sigma!r}")
    f = _as_float_image(image)
    s = float(sigma)
    k0, k1, k2 = (_derivative_kernel(s, o) for o in (0, 1, 2))
    c1 = ndi.correlate1d
    hxx = c1(c1(f, k2, axis=1, mode=mode), k0, axis=0, mode=mode)
    hyy = c1(c1(f, k2, axis=0, mode=mode), k0, axis=1, mode=mode)
    hxy = c1(c1(f, k1, axis=1, mode=mode), k1, axis=0, mode=mode)
    s2 = s * s
    return hxx * s2, hxy * s2, hyy * s2


def hessian_eigenvalues(image, sigma: float, *, mode: str = "reflect"):
    """Eigenvalues of the scale-normalized Hessian (:func:`hessian_matrix`), sorted by magnitude.

    Parameters
    ----------
    image : array_like
        2-D image (see the module docstring for the grey scale).
    sigma : float
        Gaussian scale in px (> 0).
    mode : str, optional
        Border handling (default "reflect").

    Returns
    -------
    l_small, l_large : numpy.ndarray
        float64 arrays with ``|l_small| <= |l_large|`` (closed form of the
        symmetric 2 x 2 eigenproblem). On a bright line ``l_large`` is
        strongly negative (intensity falls off across the line) and
        ``l_small ~ 0``.
    """
    hxx, hxy, hyy = hessian_matrix(image, sigma, mode=mode)
    half_trace = 0.5 * (hxx + hyy)
    root = np.sqrt(0.25 * (hxx - hyy) ** 2 + hxy**2)
    mu1 = half_trace + root
    mu2 = half_trace - root
    swap = np.abs(mu1) > np.abs(mu2)
    l_small = np.where(swap, mu2, mu1)
    l_large = np.where(swap, mu1, mu2)
    return l_small, l_large


def frangi(
    image,
    sigmas=(1, 2, 3, 4),
    alpha: float = 0.5,
    beta: float = 15.0,
    black_ridges: bool = False,
    *,
    mode: str = "reflect",
) -> np.ndarray:
    """Frangi vesselness filter in 2-D (thesis Fig. 8c; Frangi et al. 1998).

    For each scale ``s`` in ``sigmas`` the scale-normalized Hessian
    eigenvalues ``l1, l2`` with ``|l1| <= |l2|`` are computed
    (:func:`hessian_eigenvalues`) and

    .. math::

        R_B = l_1 / l_2, \\qquad S = \\sqrt{l_1^2 + l_2^2},

        V_s = \\exp\\left(-\\frac{R_B^2}{2\\,\\alpha^2}\\right)
              \\left(1 - \\exp\\left(-\\frac{S^2}{2\\,\\beta^2}\\right)\\right),

    set to 0 where ``l2 > 0`` for bright ridges (``black_ridges=False``, the
    needle in a B-mode image) or where ``l2 < 0`` for dark ridges, and 0
    where the image is flat (``|l2| <= 1e-10 max|I|``, the rounding level of
    the derivative kernels). The output is the maximum of ``V_s`` over the
    scales.

    Which parameter controls what: Frangi's 3-D filter has three constants,
    alpha (plate vs line, ``R_A``), beta (blob vs line, ``R_B``) and c
    (structureness, ``S``). In 2-D there is no ``R_A``, so only two remain,
    and the thesis' "alpha = 0.5, beta = 15" are those two under the naming of
    the widely used MATLAB FrangiFilter2D (``FrangiBetaOne = 0.5``,
    ``FrangiBetaTwo = 15``, its defaults): here ``alpha`` is Frangi's beta,
    the blobness sensitivity acting on ``R_B`` (dimensionless), and ``beta``
    is Frangi's c, the structureness sensitivity acting on ``S`` (grey levels,
    because ``S`` is a scale-normalized second derivative of a 0..255 image).
    In scikit-image's ``frangi`` the same two are ``beta`` and ``gamma``
    (its ``alpha`` only acts in 3-D, and its default ``gamma`` is half the
    maximum Hessian norm per scale instead of a fixed constant).

    Parameters
    ----------
    image : array_like
        2-D image ``img[y, x]``; integer/bool/colour input converted by
        :func:`needleloc.io.as_gray_u8`, float used as given (0..255 scale).
    sigmas : sequence of float, optional
        Gaussian scales in px (default 1, 2, 3, 4: a 22G shaft is about
        0.7 mm = 12 px thick at 0.06 mm/px, its bright core a few px).
    alpha : float, optional
        Blobness sensitivity (Frangi's beta, on ``R_B``), default 0.5.
    beta : float, optional
        Structureness sensitivity (Frangi's c, on ``S``, grey levels),
        default 15.
    black_ridges : bool, optional
        False (default): enhance bright lines on a dark background (needles
        in B-mode). True: dark lines (vessels in angiograms).
    mode : str, optional
        Border handling of the Gaussian derivatives (default "reflect").

    Returns
    -------
    numpy.ndarray
        float64 vesselness in [0, 1), same shape as ``image``; exactly 0 on a
        flat image.
    """
    if not alpha > 0 or not beta > 0:
        raise ValueError(f"alpha and beta must be > 0, got alpha={alpha!r}, beta={beta!r}")
    sig = [float(s) for s in np.atleast_1d(np.asarray(sigmas, dtype=float))]
    if not sig:
        raise ValueError("sigmas must hold at least one scale")
    f = _as_float_image(image)
    out = np.zeros_like(f)
    two_a2 = 2.0 * alpha**2
    two_b2 = 2.0 * beta**2
    flat_tol = 1e-10 * max(1.0, float(np.abs(f).max()))  # rounding level of the kernels
    for s in sig:
        l1, l2 = hessian_eigenvalues(f, s, mode=mode)
        nonflat = np.abs(l2) > flat_tol
        rb2 = np.divide(l1 * l1, l2 * l2, out=np.zeros_like(l1), where=nonflat)
        s2 = l1 * l1 + l2 * l2
        v = np.exp(-rb2 / two_a2) * (1.0 - np.exp(-s2 / two_b2))
        wrong_sign = (l2 < 0) if black_ridges else (l2 > 0)
        v[wrong_sign | ~nonflat] = 0.0
        np.maximum(out, v, out=out)
    return out


def variance_map(image, size: int = 7) -> np.ndarray:
    """Local grey-level variance in a ``size x size`` window (thesis Fig. 8d).

    ``Var = E[x^2] - E[x]^2`` with both means taken by a normalized box
    filter (``cv2.boxFilter`` in float64, borders mirrored without repeating
    the edge pixel, ``BORDER_REFLECT_101``), the population variance (divide
    by ``size**2``), clipped at 0 against rounding.

    Parameters
    ----------
    image : array_like
        2-D image; see the module docstring for the grey scale.
    size : int, optional
        Odd window side in px (default 7).

    Returns
    -------
    numpy.ndarray
        float64 variance in grey levels squared, same shape as ``image``.
    """
    if int(size) != size or size < 1 or size % 2 == 0:
        raise ValueError(f"size must be an odd positive integer (px), got {size!r}")
    size = int(size)
    f = _as_float_image(image)
    k = (size, size)
    mean = cv2.boxFilter(f, cv2.CV_64F, k, normalize=True, borderType=cv2.BORDER_REFLECT_101)
    mean_sq = cv2.boxFilter(f * f, cv2.CV_64F, k, normalize=True, borderType=cv2.BORDER_REFLECT_101)
    var = mean_sq - mean * mean
    np.maximum(var, 0.0, out=var)
    return var


def fixed_threshold(image, t: float) -> np.ndarray:
    """Binary image at a fixed grey level (thesis Fig. 8e-f, T = 128 and 180).

    Parameters
    ----------
    image : array_like
        Image, converted by :func:`needleloc.io.as_gray_u8`.
    t : float
        Threshold grey level in [0, 255]; pixels strictly above ``t`` are set
        (``cv2.threshold`` with ``THRESH_BINARY``).

    Returns
    -------
    numpy.ndarray
        uint8 image with values 0 and 255, same shape as ``image``.
    """
    t = float(t)
    if not 0.0 <= t <= 255.0:
        raise ValueError(f"threshold t must be a grey level in [0, 255], got {t!r}")
    img = as_gray_u8(image)
    _, binary = cv2.threshold(img, t, 255, cv2.THRESH_BINARY)
    return binary
