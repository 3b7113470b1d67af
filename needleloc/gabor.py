"""Gabor line filter (thesis section 4.1, eqs. 8-12).

Kernel (eqs. 8-11), in image coordinates (x = column to the right, y = row
downward, origin at the kernel centre)::

    x' =  x cos(theta) + y sin(theta)
    y' = -x sin(theta) + y cos(theta)
    g(x, y) = exp(-(x'^2 + y'^2) / (2 sigma^2)) * exp(j 2 pi x' / lambda)
    Re{g} = exp(...) cos(2 pi x' / lambda),   Im{g} = exp(...) sin(2 pi x' / lambda)

and the line-filtered image is the convolution ``I_g = I * Im{g}`` (eq. 12).

Orientation. The odd (imaginary) part varies along x', so its stripes run
along ``theta + 90`` deg: a needle at ``angle_deg`` (conventions C3) is
enhanced by ``theta = angle_deg + 90``; conversely
``angle_deg = (theta - 90) mod 180`` (:func:`theta_from_angle`,
:func:`angle_from_theta`). The source's theta 135 is a needle at 45 deg, 225
one at 135 deg, its 122.43 -> 32.43 and 230.44 -> 140.44. With theta in
[90, 270) the positive lobe of Im{g} lies on the ``(cos theta, sin theta)``
side of a bright line, i.e. below a left-entry needle and above a right-entry
one; the localizer accounts for that offset.

Wavelength-sigma relation (errata E7). The thesis prints
``lambda = 0.56 sigma``; the usual one-octave-bandwidth Gabor relation is the
inverse, ``sigma = 0.56 lambda``. Both are available as ``relation="thesis"``
and ``relation="octave"``. The default here is ``"octave"``: measured on the
synthetic and the simulated (PyMUST) needles, the octave kernel tuned to the
shaft (``lambda = 2 x shaft thickness``, so that the positive half-period of
Im{g} covers the shaft) gives a clearly higher shaft-to-speckle contrast than
the thesis form at any sigma (whose carrier, 10 periods under the envelope, is
a narrow-band texture detector that responds to speckle grain), see
``DEFAULT_RELATION`` and the tests.

Fast evaluation (``method="fft"``). Eq. (12) is a linear convolution with a
``k x k`` kernel (k = 81 for the 22G defaults), which ``cv2.filter2D`` costs
about 5 ms per 640 x 480 frame on one core. The same convolution is computed
exactly through the convolution theorem: the image is extended by the
kernel radius r with the same border rule (``cv2.copyMakeBorder``), both the
extended image P and the kernel (zero-padded to an FFT-friendly size
``M >= size(P)``) are transformed (``cv2.dft``), multiplied
(``cv2.mulSpectrums``) and transformed back. Because ``M >= size(P)`` no
circular wrap-around reaches the output pixels, so the result equals the
direct one up to float32 rounding (the tests check it to 1e-5 of the peak
response, borders included). The sampled kernel of eqs. (8)-(11) is built
from its exact rank-2 separable form
``Im{g} = G(x) G(y) [sin(w c x) cos(w s y) + cos(w c x) sin(w s y)]`` with
``w = 2 pi / lambda``, ``c, s = cos, sin theta`` (the isotropic envelope is
a product ``G(x) G(y)`` and ``sin(a + b)`` expands), which is cheaper to
evaluate than the 2-D formula and identical to it.

Convolution vs correlation. ``cv2.filter2D`` computes a correlation; a
convolution is a correlation with the kernel flipped in both axes. The code
flips the kernel explicitly. (For the odd part the flip only changes the sign,
``Im{g}(-x, -y) = -Im{g}(x, y)``, so forgetting it would invert I_g; the even
part is unchanged by the flip.) The tests check against
``scipy.signal.convolve2d``.
"""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np

from needleloc._scratch import buffer as _buffer

__all__ = ["gabor_kernel", "gabor_filter", "fft_convolve", "filter_bank", "theta_from_angle",
           "angle_from_theta", "default_gabor_params", "lambda_from_sigma", "resolve_params",
           "OCTAVE_FACTOR", "DEFAULT_RELATION", "DEFAULT_PIXEL_MM", "NEEDLE_DIAMETER_MM"]

#: The constant 0.56 of eq. (11)'s sigma-lambda relation.
OCTAVE_FACTOR = 0.56
#: Default relation, see the module docstring.
DEFAULT_RELATION = "octave"
#: Pixel spacing of the reference images (mm per px): 640 x 480 over 38.4 x 28.8 mm.
DEFAULT_PIXEL_MM = 0.06
#: Outer diameter of a 22G needle (mm).
NEEDLE_DIAMETER_MM = 0.7

_RELATIONS = ("thesis", "octave")


def theta_from_angle(angle_deg):
    """Gabor orientation ``theta`` (deg, in [90, 270)) that enhances a needle at ``angle_deg``.

    ``theta = (angle_deg mod 180) + 90``.
    """
    out = np.mod(np.asarray(angle_deg, dtype=float), 180.0) + 90.0
    return float(out) if out.ndim == 0 else out


def angle_from_theta(theta_deg):
    """Needle angle (deg, in [0, 180)) enhanced by Gabor orientation ``theta_deg``.

    ``angle_deg = (theta_deg - 90) mod 180``.
    """
    out = np.mod(np.asarray(theta_deg, dtype=float) - 90.0, 180.0)
    return float(out) if out.ndim == 0 else out


def lambda_from_sigma(sigma: float, relation: str = DEFAULT_RELATION) -> float:
    """Carrier wavelength (px) for a Gaussian width ``sigma`` (px).

    ``relation="thesis"``: ``lambda = 0.56 sigma`` (eq. 11 as printed);
    ``relation="octave"``: ``sigma = 0.56 lambda``, i.e. ``lambda = sigma / 0.56``.
    """
    if relation == "thesis":
        return OCTAVE_FACTOR * float(sigma)
    if relation == "octave":
        return float(sigma) / OCTAVE_FACTOR
    raise ValueError(f"relation must be one of {_RELATIONS}, got {relation!r}")


def default_gabor_params(pixel_mm: float | None = None, *,
                         needle_diameter_mm: float = NEEDLE_DIAMETER_MM,
                         relation: str = DEFAULT_RELATION) -> tuple[float, float]:
    """Default ``(sigma, lambda)`` in px for a needle of ``needle_diameter_mm``.

    The positive half-period of Im{g} is matched to the shaft thickness
    ``w = needle_diameter_mm / pixel_mm`` (px): ``lambda = 2 w``.
    With ``relation="octave"`` ``sigma = 0.56 lambda``; with ``"thesis"``
    ``sigma = lambda / 0.56``. For a 22G needle (0.7 mm) at 0.06 mm/px:
    w = 11.7 px, lambda = 23.3 px, sigma = 13.1 px (octave) or 41.7 px (thesis).

    Parameters
    ----------
    pixel_mm : float or None
        mm per px; None uses :data:`DEFAULT_PIXEL_MM` (0.06).
    needle_diameter_mm : float
    relation : {"octave", "thesis"}

    Returns
    -------
    (sigma_px, lambda_px) : tuple of float
    """
    px = DEFAULT_PIXEL_MM if pixel_mm is None else float(pixel_mm)
    if not px > 0:
        raise ValueError("pixel_mm must be positive")
    w = needle_diameter_mm / px
    lambd = 2.0 * w
    if relation == "octave":
        return OCTAVE_FACTOR * lambd, lambd
    if relation == "thesis":
        return lambd / OCTAVE_FACTOR, lambd
    raise ValueError(f"relation must be one of {_RELATIONS}, got {relation!r}")


def resolve_params(sigma=None, lambd=None, *, pixel_mm=None, relation: str = DEFAULT_RELATION):
    """Complete a ``(sigma, lambda)`` pair in px: defaults for what is missing.

    Both None -> :func:`default_gabor_params` for ``pixel_mm``; one given ->
    the other from ``relation`` (eq. 9 as printed, or the one-octave form).

    Returns
    -------
    (sigma_px, lambda_px) : tuple of float, both > 0
    """
    if sigma is None and lambd is None:
        sigma, lambd = default_gabor_params(pixel_mm, relation=relation)
    elif sigma is None:
        lambd = float(lambd)
        sigma = lambd / OCTAVE_FACTOR if relation == "thesis" else OCTAVE_FACTOR * lambd
    elif lambd is None:
        lambd = lambda_from_sigma(sigma, relation)
    sigma, lambd = float(sigma), float(lambd)
    if relation not in _RELATIONS:
        raise ValueError(f"relation must be one of {_RELATIONS}, got {relation!r}")
    if not (sigma > 0 and lambd > 0):
        raise ValueError("sigma and lambd must be positive")
    return sigma, lambd



def gabor_kernel(theta_deg: float, sigma: float | None = None, lambd: float | None = None, *,
                 relation: str = DEFAULT_RELATION, ksize: int | None = None,
                 part: str = "imag") -> np.ndarray:
    """Gabor kernel of eqs. (8)-(11), sampled on a ``ksize x ksize`` grid.

    Parameters
    ----------
    theta_deg : float
        Orientation theta (deg); a needle at ``angle_deg`` wants ``theta = angle_deg + 90``.
    sigma : float or None
        Gaussian standard deviation (px). None with ``lambd=None``: the defaults of
        :func:`default_gabor_params` (0.06 mm/px, 22G).
    lambd : float or None
        Carrier wavelength (px). None: from ``sigma`` by ``relation``.
    relation : {"octave", "thesis"}
        ``sigma = 0.56 lambda`` (octave, default) or ``lambda = 0.56 sigma``
        (eq. 11 as printed). Only used to fill in a missing sigma or lambda.
    ksize : int or None
        Odd kernel size (px); default ``2 ceil(3 sigma) + 1``.
    part : {"imag", "real", "complex"}
        Im{g} (the line filter of eq. 12), Re{g}, or the complex g.

    Returns
    -------
    ndarray (ksize, ksize)
        float64 (complex128 for ``part="complex"``); element ``[r, c]`` is
        g at ``x = c - ksize//2``, ``y = r - ksize//2``. No normalisation
        (the equations have none).
    """
    sigma, lambd = resolve_params(sigma, lambd, relation=relation)
    if ksize is None:
        ksize = 2 * int(math.ceil(3.0 * sigma)) + 1
    ksize = int(ksize)
    if ksize < 1 or ksize % 2 == 0:
        raise ValueError("ksize must be a positive odd integer")
    r = ksize // 2
    y, x = np.mgrid[-r:r + 1, -r:r + 1].astype(np.float64)
    th = math.radians(theta_deg)
    xp = x * math.cos(th) + y * math.sin(th)
    yp = -x * math.sin(th) + y * math.cos(th)
    env = np.exp(-(xp * xp + yp * yp) / (2.0 * sigma * sigma))
    phase = 2.0 * math.pi * xp / lambd
    if part == "imag":
        return env * np.sin(phase)
    if part == "real":
        return env * np.cos(phase)
    if part == "complex":
        return env * np.exp(1j * phase)
    raise ValueError("part must be 'imag', 'real' or 'complex'")


def _separable_kernel(theta_deg, sigma, lambd, ksize, part):
    """The sampled kernel of eqs. (8)-(11) from its rank-2 separable form (float32).

    ``env * sin(w x')`` with ``x' = c x + s y``: ``G(y) G(x) [sin(w c x) cos(w s y)
    + cos(w c x) sin(w s y)]``; the real part uses ``cos(a + b)``. Equal to
    :func:`gabor_kernel` up to float64 rounding (tested).
    """
    r = ksize // 2
    t = np.arange(-r, r + 1, dtype=np.float64)
    g = np.exp(-t * t / (2.0 * sigma * sigma))
    th = math.radians(theta_deg)
    w = 2.0 * math.pi / lambd
    cx, sx = np.cos(w * math.cos(th) * t), np.sin(w * math.cos(th) * t)
    cy, sy = np.cos(w * math.sin(th) * t), np.sin(w * math.sin(th) * t)
    gx_s, gx_c, gy_s, gy_c = g * sx, g * cx, g * sy, g * cy
    if part == "imag":
        k = np.outer(gy_c, gx_s) + np.outer(gy_s, gx_c)
    else:
        k = np.outer(gy_c, gx_c) - np.outer(gy_s, gx_s)
    return k.astype(np.float32)


@functools.lru_cache(maxsize=16)
def _dft_size(h: int, w: int, r: int) -> tuple[int, int]:
    return cv2.getOptimalDFTSize(h + 2 * r), cv2.getOptimalDFTSize(w + 2 * r)


def fft_convolve(src32, kernel32, border: int = cv2.BORDER_REFLECT) -> np.ndarray:
    """Exact 'same'-size 2-D convolution through the DFT (float32).

    Equivalent to ``cv2.filter2D(src, CV_32F, kernel[::-1, ::-1], borderType=border)``
    (a convolution with the given border rule) up to float32 rounding; see the
    module docstring. ``kernel32`` must be square with an odd side ``2 r + 1``.

    With ``P`` the image extended by ``r`` px (``border``) and the kernel stored
    unshifted at ``[0, 2r]^2`` of an ``M_y x M_x`` zero array, the circular
    convolution ``out'[i] = sum_j k[j] P[(i - j) mod M]`` equals the centred
    linear convolution at image pixel ``y`` for ``i = y + 2r`` (no wrap-around
    because ``M >= size(P)``).
    """
    h, w = src32.shape
    kh, kw = kernel32.shape
    if kh != kw or kh % 2 == 0:
        raise ValueError("kernel must be square with an odd side")
    r = kh // 2
    mh, mw = _dft_size(h, w, r)
    pad = cv2.copyMakeBorder(src32, r, mh - h - r, r, mw - w - r, border)
    kk = np.zeros((mh, mw), np.float32)
    kk[:kh, :kw] = kernel32
    spec = cv2.mulSpectrums(cv2.dft(pad), cv2.dft(kk, nonzeroRows=kh), 0)
    out = cv2.idft(spec, flags=cv2.DFT_SCALE | cv2.DFT_REAL_OUTPUT, nonzeroRows=2 * r + h)
    return out[2 * r:2 * r + h, 2 * r:2 * r + w]


_METHODS = ("direct", "fft")


def _fft_convolve_ws(src32, kernel32, border: int = cv2.BORDER_REFLECT) -> np.ndarray:
    """:func:`fft_convolve` in two per-thread scratch buffers (transforms in place).

    Returns a view into a scratch buffer, overwritten by the next call in this thread.
    """
    h, w = src32.shape
    kh = kernel32.shape[0]
    r = kh // 2
    mh, mw = _dft_size(h, w, r)
    pad = _buffer("fft_pad", (mh, mw), np.float32)
    pad = cv2.copyMakeBorder(src32, r, mh - h - r, r, mw - w - r, border, dst=pad)
    kk = _buffer("fft_kernel", (mh, mw), np.float32)
    kk[:kh, :] = 0.0                     # rows >= kh are never read (nonzeroRows)
    kk[:kh, :kh] = kernel32
    pad = cv2.dft(pad, dst=pad)
    kk = cv2.dft(kk, dst=kk, nonzeroRows=kh)
    pad = cv2.mulSpectrums(pad, kk, 0, pad)
    pad = cv2.idft(pad, dst=pad, flags=cv2.DFT_SCALE | cv2.DFT_REAL_OUTPUT)
    return pad[2 * r:2 * r + h, 2 * r:2 * r + w]


def gabor_filter_ws(image, theta_deg: float, sigma: float, lambd: float, *,
                    ksize: int | None = None, method: str = "fft",
                    border: int = cv2.BORDER_REFLECT) -> np.ndarray:
    """Eq. (12) (``part="imag"``) for internal use: a scratch-buffer view for ``method="fft"``.

    The result is overwritten by the next call in the same thread; copy it to keep it.
    """
    src = np.asarray(image, dtype=np.float32)
    if method == "direct":
        return gabor_filter(src, theta_deg, sigma, lambd, ksize=ksize, border=border)
    ks = 2 * int(math.ceil(3.0 * sigma)) + 1 if ksize is None else int(ksize)
    return _fft_convolve_ws(src, _separable_kernel(theta_deg, sigma, lambd, ks, "imag"), border)


def gabor_filter(image, theta_deg: float, sigma: float | None = None,
                 lambd: float | None = None, *, relation: str = DEFAULT_RELATION,
                 ksize: int | None = None, part: str = "imag",
                 border: int = cv2.BORDER_REFLECT, method: str = "direct") -> np.ndarray:
    """Line-filtered image ``I_g = I * Im{g}`` (eq. 12), a true 2-D convolution.

    Parameters
    ----------
    image : 2-D array
        Greyscale image (any real dtype; converted to float32).
    theta_deg, sigma, lambd, relation, ksize, part
        As in :func:`gabor_kernel`. ``part="imag"`` is eq. (12).
    border : int
        OpenCV border mode (default ``cv2.BORDER_REFLECT``, which equals
        ``scipy.signal.convolve2d(..., boundary="symm")``).
    method : {"direct", "fft"}
        ``"direct"``: ``cv2.filter2D`` with the flipped kernel (the reference);
        ``"fft"``: the same convolution through the DFT (:func:`fft_convolve`),
        about twice as fast for the default 81 x 81 kernel on one core and
        equal to the direct one up to float32 rounding.

    Returns
    -------
    ndarray
        float32 (complex64 for ``part="complex"``), same shape as ``image``.
    """
    img = np.asarray(image)
    if img.ndim != 2:
        raise ValueError("image must be 2-D")
    if method not in _METHODS:
        raise ValueError(f"method must be one of {_METHODS}, got {method!r}")
    src = img.astype(np.float32, copy=False)
    if part == "complex":
        re = gabor_filter(src, theta_deg, sigma, lambd, relation=relation, ksize=ksize,
                          part="real", border=border, method=method)
        im = gabor_filter(src, theta_deg, sigma, lambd, relation=relation, ksize=ksize,
                          part="imag", border=border, method=method)
        return (re + 1j * im).astype(np.complex64)
    if method == "fft":
        sigma_, lambd_ = resolve_params(sigma, lambd, relation=relation)
        ks = 2 * int(math.ceil(3.0 * sigma_)) + 1 if ksize is None else int(ksize)
        if ks < 1 or ks % 2 == 0:
            raise ValueError("ksize must be a positive odd integer")
        if part not in ("imag", "real"):
            raise ValueError("part must be 'imag', 'real' or 'complex'")
        return fft_convolve(src, _separable_kernel(theta_deg, sigma_, lambd_, ks, part), border)
    k = gabor_kernel(theta_deg, sigma, lambd, relation=relation, ksize=ksize, part=part)
    k = np.ascontiguousarray(k[::-1, ::-1], dtype=np.float32)  # convolution = correlation with flip
    return cv2.filter2D(src, cv2.CV_32F, k, borderType=border)


def filter_bank(image, thetas_deg=range(0, 180, 30), sigma: float | None = None,
                lambd: float | None = None, **kwargs) -> np.ndarray:
    """Gabor responses for several orientations (thesis Fig. 10).

    Parameters
    ----------
    image : 2-D array
    thetas_deg : iterable of float
        Orientations (deg); default 0, 30, ..., 150 as in Fig. 10.
    sigma, lambd, **kwargs
        Passed to :func:`gabor_filter`.

    Returns
    -------
    ndarray (n_theta, H, W) float32
    """
    thetas = list(thetas_deg)
    return np.stack([gabor_filter(image, t, sigma, lambd, **kwargs) for t in thetas])
