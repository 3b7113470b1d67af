"""Teaching helpers for notebook 3, *The Gabor filter* (thesis section 4.1, Figs. 8 and 10).

Everything the notebook computes, plots or checks lives here so that the tests
can run it without a kernel:

* sample images and their ground truth (:func:`sample_names`, :func:`load_sample`);
* kernel anatomy, eqs. (8)-(11): :func:`kernel_figure`, :func:`relation_table`,
  :func:`relation_figure` (the printed eq. 9, ``lambda = 0.56 sigma``, against
  the one-octave relation ``sigma = 0.56 lambda``; errata E7);
* the filter bank of Fig. 10 (:func:`filter_bank_figure`) and the orientation
  tuning behind it (:func:`orientation_tuning`, :func:`tuning_figure`);
* Fig. 8, Gabor against Frangi, the variance map and fixed thresholds
  (:func:`comparison_figure`);
* the parameter explorer (:func:`render_gabor`, :func:`make_gabor_explorer`);
* the exercise checkers :func:`check_3_1` (write Im{g} yourself), :func:`check_3_2`
  (theta for a needle angle), :func:`check_3_3` (measure the sigma-lambda relation's
  effect with :func:`needleloc.evaluate.evaluate`).

Conventions (C1 of docs/errata.md): ``x`` = column, ``y`` = row (downward), images
indexed ``img[y, x]``; needle ``angle_deg = atan2(dy, dx) mod 180``; the Gabor
orientation that enhances a needle at ``angle_deg`` is
``theta = angle_deg + 90`` (in [90, 270), :func:`needleloc.gabor.theta_from_angle`).
Lengths are in pixels (0.06 mm/px on the samples) unless a name says ``_mm``.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path

import numpy as np

from needleloc import compare as _compare
from needleloc import evaluate as _evaluate
from needleloc import gabor as _gabor
from needleloc.io import read_image
from coursework import DATA, Check, Explorer, not_answered

__all__ = [
    "DATA", "SAMPLES", "TRUTH", "PIXEL_MM", "sample_names", "load_sample", "needle_samples",
    "line_contrast", "new_figure", "kernel_figure", "relation_table", "relation_figure", "contrast_table",
    "filter_bank_figure", "orientation_tuning", "tuning_figure", "comparison_figure",
    "render_gabor", "make_gabor_explorer", "check_3_1", "check_3_2", "check_3_3",
    "EX1_CASES", "EX1_IMAGES", "EX2_ANGLE_DEG", "EX3_RELATIONS",
]

#: The 33 PyMUST sample images.
SAMPLES = DATA / "samples"
#: Their ground truth (:func:`needleloc.evaluate.load_truth` format).
TRUTH = SAMPLES / "truth.json"
#: Pixel spacing of the samples (mm per px).
PIXEL_MM = 0.06


# --------------------------------------------------------------------------- samples

@functools.lru_cache(maxsize=1)
def _truth_set():
    return _evaluate.load_truth(TRUTH)


def sample_names(needle_only: bool = False) -> list[str]:
    """File names of the sample images (in ``truth.json`` order).

    Parameters
    ----------
    needle_only : bool
        Only the 28 images that show a needle.
    """
    return [t.image for t in _truth_set().images if t.needle or not needle_only]


def needle_samples() -> list[str]:
    """The sample images with a needle (``sample_names(needle_only=True)``)."""
    return sample_names(needle_only=True)


@functools.lru_cache(maxsize=64)
def _read(name: str) -> np.ndarray:
    img = read_image(SAMPLES / name)
    img.setflags(write=False)
    return img


def load_sample(name: str):
    """One sample image and its ground truth.

    Parameters
    ----------
    name : str
        File name in ``data/samples`` (e.g. ``"agar_L35_01.png"``).

    Returns
    -------
    (image, truth) : uint8 (480, 640) array (read-only, cached) and
        :class:`needleloc.evaluate.TruthImage` (``entry``, ``tip`` in px, ``angle_deg``).
    """
    for t in _truth_set().images:
        if t.image == name:
            return _read(name), t
    names = sample_names()
    import difflib
    close = difflib.get_close_matches(str(name), names, n=3)
    raise ValueError(f"no sample image {name!r}" + (f"; did you mean {close}?" if close else
                     f"; choose one of {names}"))


def new_figure(**kwargs):
    """A :class:`matplotlib.figure.Figure` with an Agg canvas (drawable without pyplot).

    Keyword arguments go to ``Figure`` (``figsize``, ``layout``...). The figure
    is not registered with pyplot, so it needs no closing; a notebook shows it
    when it is a cell's value.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(**kwargs)
    FigureCanvasAgg(fig)
    return fig


def _display(img, step: int = 1):
    """Every ``step``-th pixel, for fast display."""
    return np.asarray(img)[::step, ::step]


# --------------------------------------------------------------------------- contrast

def line_contrast(response, entry, tip, lambd: float, *, step_px: float = 2.0) -> float:
    """Shaft-to-background contrast of a filter response along a known needle.

    The response is sampled along the true shaft (``entry`` -> ``tip``), on
    parallel lines offset by ``-lambda/2 .. +lambda/2`` px across it (the
    positive lobe of the odd filter sits about ``lambda/4`` beside the shaft);
    the best offset's mean, minus the image median, is divided by the robust
    spread of the whole response (1.4826 x MAD). Dimensionless; about 0 when
    the filter does not see the needle.

    Parameters
    ----------
    response : 2-D array
        Filter output, indexed ``[y, x]``.
    entry, tip : (2,) array_like
        Needle ends ``(x, y)`` px.
    lambd : float
        Carrier wavelength (px), sets the offsets searched.
    step_px : float
        Sampling step along the shaft (px).
    """
    r = np.asarray(response, dtype=np.float64)
    if r.ndim != 2:
        raise ValueError(f"response must be 2-D, got shape {r.shape}")
    if not (lambd > 0):
        raise ValueError(f"lambd must be > 0 px, got {lambd}")
    e, t = np.asarray(entry, float), np.asarray(tip, float)
    d = t - e
    length = float(np.hypot(*d))
    if length < 1:
        raise ValueError("entry and tip must be at least 1 px apart")
    u = d / length
    n = np.array([-u[1], u[0]])
    s = np.arange(0.0, length, step_px)
    h, w = r.shape
    best = -np.inf
    for off in np.arange(-lambd / 2, lambd / 2 + 1e-9, 1.0):
        p = e + s[:, None] * u + off * n
        x = np.clip(np.round(p[:, 0]).astype(int), 0, w - 1)
        y = np.clip(np.round(p[:, 1]).astype(int), 0, h - 1)
        best = max(best, float(r[y, x].mean()))
    med = float(np.median(r))
    spread = 1.4826 * float(np.median(np.abs(r - med)))
    return (best - med) / spread if spread > 0 else 0.0


# --------------------------------------------------------------------------- kernel anatomy

def kernel_figure(sigma: float = None, lambd: float = None, theta_deg: float = 90.0, *,
                  relation: str = "octave"):
    """Real and imaginary parts of the kernel (eq. 11) and their profile along x'.

    Parameters
    ----------
    sigma, lambd : float or None
        Gaussian width and carrier wavelength (px); missing ones as
        :func:`needleloc.gabor.resolve_params` (``relation``; both None: the
        22G defaults at 0.06 mm/px, sigma = 13.1, lambda = 23.3 px).
    theta_deg : float
        Orientation theta (deg).
    relation : {"octave", "thesis"}

    Returns
    -------
    matplotlib.figure.Figure
        Three axes: Re{g}, Im{g} (images, x right, y down) and the profile
        across the stripes (along x') with the Gaussian envelope.
    """
    sigma, lambd = _gabor.resolve_params(sigma, lambd, relation=relation)
    re = _gabor.gabor_kernel(theta_deg, sigma, lambd, part="real")
    im = _gabor.gabor_kernel(theta_deg, sigma, lambd, part="imag")
    r = re.shape[0] // 2
    fig = new_figure(figsize=(11, 3.4), layout="constrained")
    axs = fig.subplots(1, 3)
    ext = (-r - 0.5, r + 0.5, r + 0.5, -r - 0.5)
    for ax, k, name in ((axs[0], re, "Re{g} (even, eq. 11)"), (axs[1], im, "Im{g} (odd, eq. 11-12)")):
        ax.imshow(k, cmap="RdBu_r", vmin=-1, vmax=1, extent=ext)
        ax.set_title(name)
        ax.set_xlabel("x (px, column)")
        ax.set_ylabel("y (px, row, down)")
        c, s = math.cos(math.radians(theta_deg)), math.sin(math.radians(theta_deg))
        ax.annotate("", xy=(0.8 * r * c, 0.8 * r * s), xytext=(0, 0),
                    arrowprops=dict(arrowstyle="->", color="k"))
        ax.text(0.85 * r * c, 0.85 * r * s, "x'", ha="center", va="center")
    xp = np.linspace(-r, r, 4 * r + 1)
    env = np.exp(-xp ** 2 / (2 * sigma ** 2))
    ax = axs[2]
    ax.plot(xp, env * np.cos(2 * np.pi * xp / lambd), label="Re (cos)")
    ax.plot(xp, env * np.sin(2 * np.pi * xp / lambd), label="Im (sin)")
    ax.plot(xp, env, "k--", lw=0.8, label="envelope")
    ax.set_xlabel("x' (px, across the stripes)")
    ax.set_title(f"profile, {sigma / lambd:.2f} wavelengths per sigma")
    ax.legend(fontsize=8, loc="lower right")
    fig.suptitle(f"Gabor kernel: sigma = {sigma:.1f} px, lambda = {lambd:.1f} px, "
                 f"theta = {theta_deg:.0f} deg (stripes along {(theta_deg + 90) % 180:.0f} deg), "
                 f"{re.shape[0]} x {re.shape[1]} px")
    return fig


def relation_table(sigmas_px=(5.0, 10.0, 13.07, 20.0, 41.67)):
    """Wavelength for given sigmas under both relations (errata E7).

    Returns
    -------
    pandas.DataFrame
        ``sigma_px``, ``lambda_octave_px`` (sigma / 0.56, the one-octave
        relation, the toolkit's default), ``lambda_thesis_px`` (0.56 sigma,
        eq. 9 as printed), and the number of carrier periods per sigma for
        each (``sigma / lambda``: 0.56 vs 1.79).
    """
    import pandas as pd

    rows = []
    for s in sigmas_px:
        lo = _gabor.lambda_from_sigma(s, "octave")
        lt = _gabor.lambda_from_sigma(s, "thesis")
        rows.append(dict(sigma_px=s, lambda_octave_px=lo, lambda_thesis_px=lt,
                         periods_per_sigma_octave=s / lo, periods_per_sigma_thesis=s / lt))
    return pd.DataFrame(rows)


def relation_figure(name: str = "water_L45_01.png"):
    """Octave kernel vs thesis kernel (same lambda = 23.3 px) and their responses on a sample.

    Both kernels have the carrier tuned to the 22G shaft (lambda = 2 x 0.7 mm
    / 0.06 mm/px); the octave one has sigma = 0.56 lambda = 13.1 px, the
    thesis one sigma = lambda / 0.56 = 41.7 px (eq. 9 as printed, read for
    sigma). Each response's :func:`line_contrast` is in the title.

    Returns
    -------
    matplotlib.figure.Figure
        2 x 2 axes: kernels (top), positive part of the responses (bottom).
    """
    img, t = load_sample(name)
    theta = _gabor.theta_from_angle(t.angle_deg)
    fig = new_figure(figsize=(10, 7), layout="constrained")
    axs = fig.subplots(2, 2)
    for j, rel in enumerate(("octave", "thesis")):
        s, lam = _gabor.resolve_params(relation=rel)
        k = _gabor.gabor_kernel(theta, s, lam)
        resp = _gabor.gabor_filter(img, theta, s, lam, method="fft")
        c = line_contrast(resp, t.entry, t.tip, lam)
        label = "octave: sigma = 0.56 lambda" if rel == "octave" else "thesis eq. 9: lambda = 0.56 sigma"
        axs[0, j].imshow(k, cmap="RdBu_r")
        axs[0, j].set_title(f"{label}\nsigma = {s:.1f} px, lambda = {lam:.1f} px, {k.shape[0]} px kernel",
                            fontsize=11)
        axs[1, j].imshow(_display(np.maximum(resp, 0), 2), cmap="gray")
        axs[1, j].set_title(f"positive part of I_g on {name}\nshaft contrast {c:.1f}", fontsize=11)
        for ax in axs[:, j]:
            ax.set_xticks([])
            ax.set_yticks([])
    fig.suptitle("The sigma-lambda relation: one octave (default) vs eq. 9 as printed (errata E7)")
    return fig


def contrast_table(names=None, *, relations=("octave", "thesis")):
    """Shaft contrast (:func:`line_contrast`) of the correctly oriented filter on several samples.

    Parameters
    ----------
    names : list of str or None
        Sample images with a needle (default: the first six).
    relations : tuple of str
        Relations compared, each with the 22G default lambda (23.3 px).

    Returns
    -------
    pandas.DataFrame
        One row per image (``image``, ``medium``, ``angle_deg``) and one
        ``contrast_<relation>`` column per relation.
    """
    import pandas as pd

    names = needle_samples()[:6] if names is None else list(names)
    rows = []
    for nm in names:
        img, t = load_sample(nm)
        if not t.needle:
            raise ValueError(f"{nm} has no needle")
        theta = _gabor.theta_from_angle(t.angle_deg)
        row = dict(image=nm, medium=t.medium, angle_deg=t.angle_deg)
        for rel in relations:
            s, lam = _gabor.resolve_params(relation=rel)
            resp = _gabor.gabor_filter(img, theta, s, lam, method="fft")
            row[f"contrast_{rel}"] = round(line_contrast(resp, t.entry, t.tip, lam), 2)
        rows.append(row)
    return pd.DataFrame(rows)


# --------------------------------------------------------------------------- Fig. 10

def filter_bank_figure(name: str = "agar_gelatin_L60_01.png", thetas_deg=range(90, 270, 30)):
    """Reproduces Fig. 10: the Gabor filter bank on one image, theta in 30-degree steps.

    Each panel is the positive part of I_g (eq. 12) at one theta, titled with
    the needle angle it enhances (``theta - 90``) and the shaft contrast. The
    default thetas 90, 120, ..., 240 enhance lines at 0, 30, ..., 150 deg with
    the toolkit's sign convention (theta in [90, 270): the shaft comes out
    positive); ``theta + 180`` gives the same stripes with the opposite sign.

    Returns
    -------
    matplotlib.figure.Figure
        The raw image and one axis per theta.
    """
    img, t = load_sample(name)
    thetas = [float(x) for x in thetas_deg]
    s, lam = _gabor.resolve_params()
    bank = _gabor.filter_bank(img, thetas, s, lam, method="fft")
    n = len(thetas) + 1
    ncol = min(4, n)
    nrow = math.ceil(n / ncol)
    fig = new_figure(figsize=(3.2 * ncol, 2.7 * nrow), layout="constrained")
    axs = np.atleast_1d(fig.subplots(nrow, ncol)).ravel()
    axs[0].imshow(_display(img, 2), cmap="gray")
    axs[0].set_title(f"raw: {name}\nneedle at {t.angle_deg:.0f} deg (theta {t.angle_deg + 90:.0f})",
                     fontsize=11)
    vmax = float(np.percentile(np.maximum(bank, 0), 99.9))
    for ax, th, resp in zip(axs[1:], thetas, bank):
        c = line_contrast(resp, t.entry, t.tip, lam) if t.needle else float("nan")
        ax.imshow(_display(np.maximum(resp, 0), 2), cmap="gray", vmin=0, vmax=vmax)
        ax.set_title(f"theta = {th:.0f} deg (lines at {(th - 90) % 180:.0f} deg)\ncontrast {c:.1f}",
                     fontsize=11)
    for ax in axs:
        ax.set_xticks([])
        ax.set_yticks([])
    for ax in axs[n:]:
        ax.set_visible(False)
    fig.suptitle("Reproduces Fig. 10 of the source: Gabor filter bank, theta in 30 deg steps "
                 "(positive part of I_g, one grey scale)")
    return fig


def orientation_tuning(name: str = "agar_gelatin_R138_01.png", thetas_deg=None, *,
                       relation: str = "octave"):
    """Shaft contrast as a function of theta for one image.

    Parameters
    ----------
    name : str
        Sample with a needle.
    thetas_deg : array_like or None
        Orientations (deg); default 90..270 in 5-degree steps.
    relation : {"octave", "thesis"}
        With the 22G default lambda.

    Returns
    -------
    pandas.DataFrame
        ``theta_deg``, ``enhanced_angle_deg`` (``theta - 90`` mod 180) and ``contrast``.
    """
    import pandas as pd

    img, t = load_sample(name)
    if not t.needle:
        raise ValueError(f"{name} has no needle")
    thetas = np.arange(90.0, 270.0, 5.0) if thetas_deg is None else np.asarray(thetas_deg, float)
    s, lam = _gabor.resolve_params(relation=relation)
    c = [line_contrast(_gabor.gabor_filter(img, th, s, lam, method="fft"), t.entry, t.tip, lam)
         for th in thetas]
    return pd.DataFrame(dict(theta_deg=thetas, enhanced_angle_deg=(thetas - 90.0) % 180.0,
                             contrast=c))


def tuning_figure(names=("agar_gelatin_R138_01.png", "gelatin_L25_01.png", "water_L15_01.png")):
    """Orientation tuning curves (contrast vs theta - 90) with the true needle angles marked."""
    fig = new_figure(figsize=(8, 3.6), layout="constrained")
    ax = fig.subplots()
    for nm in names:
        df = orientation_tuning(nm)
        _, t = load_sample(nm)
        line, = ax.plot(df.theta_deg, df.contrast, label=f"{nm} (needle {t.angle_deg:.0f} deg)")
        ax.axvline(t.angle_deg + 90.0, color=line.get_color(), ls=":")
    ax.set_xlabel("theta (deg); dotted: theta = angle_deg + 90 of the true needle")
    ax.set_ylabel("shaft contrast")
    ax.set_title("Orientation tuning: the response peaks at theta = angle_deg + 90")
    ax.legend(fontsize=8)
    return fig


# --------------------------------------------------------------------------- Fig. 8

def comparison_figure(name: str = "gelatin_L25_01.png", *, thresholds=(128, 180)):
    """Reproduces Fig. 8: Gabor vs Frangi vs variance map vs fixed thresholds on one image.

    Panels: (a) raw image, (b) positive part of the Gabor response at
    ``theta = angle_deg + 90`` (the source's image had theta = 232 deg,
    a needle at 142 deg), (c) Frangi vesselness (alpha = 0.5, beta = 15),
    (d) 7 x 7 variance map, (e)-(f) fixed thresholds T = 128 and 180. Each
    filter panel carries the shaft contrast of :func:`line_contrast`.

    Returns
    -------
    matplotlib.figure.Figure
        Six axes (2 x 3).
    """
    img, t = load_sample(name)
    s, lam = _gabor.resolve_params()
    theta = _gabor.theta_from_angle(t.angle_deg)
    resp = _gabor.gabor_filter(img, theta, s, lam, method="fft")
    g = np.maximum(resp, 0)
    fr = _compare.frangi(img, alpha=0.5, beta=15.0)
    var = _compare.variance_map(img, 7)
    panels = [("(a) raw image", img, None),
              (f"(b) Gabor, theta = {theta:.0f} deg", g, line_contrast(resp, t.entry, t.tip, lam)),
              ("(c) Frangi, alpha = 0.5, beta = 15", fr, line_contrast(fr, t.entry, t.tip, lam)),
              ("(d) variance map 7 x 7", var, line_contrast(var, t.entry, t.tip, lam))]
    for k, T in zip("ef", thresholds):
        panels.append((f"({k}) fixed threshold T = {T}", _compare.fixed_threshold(img, T), None))
    fig = new_figure(figsize=(11, 6.2), layout="constrained")
    axs = fig.subplots(2, 3).ravel()
    for ax, (title, im, c) in zip(axs, panels):
        vmax = float(np.percentile(im, 99.8)) if im.dtype != np.uint8 else 255
        ax.imshow(_display(im, 2), cmap="gray", vmin=0, vmax=vmax or None)
        ax.set_title(title + (f"\nshaft contrast {c:.1f}" if c is not None else ""), fontsize=11)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(f"Reproduces Fig. 8 of the source: needle enhancement methods on {name} "
                 f"({t.medium}, needle at {t.angle_deg:.0f} deg)")
    return fig


# --------------------------------------------------------------------------- explorer

RELATION_OPTIONS = (("free: use the lambda slider", "free"),
                    ("octave: lambda = sigma / 0.56", "octave"),
                    ("thesis eq. 9: lambda = 0.56 sigma", "thesis"))


def render_gabor(sigma: float = 13.1, lambd: float = 23.3, theta_deg: float = 125.0,
                 relation: str = "free", image: str = "agar_L35_01.png", step: int = 2):
    """Explorer callback: kernel Re/Im and the filtered sample image for one parameter set.

    Parameters
    ----------
    sigma : float
        Gaussian width (px, > 0).
    lambd : float
        Carrier wavelength (px, > 0); ignored unless ``relation="free"``.
    theta_deg : float
        Orientation (deg).
    relation : {"free", "octave", "thesis"}
        ``"free"``: use ``lambd``; otherwise lambda from sigma by that relation.
    image : str
        Sample image name.
    step : int
        The response is shown every ``step``-th pixel (the filter runs at full
        resolution through the DFT, a few ms).

    Returns
    -------
    matplotlib.figure.Figure
        Three axes: Re{g}, Im{g}, positive part of I_g; the title gives the
        shaft contrast and the theta that would be right for this needle.
    """
    if relation not in ("free", "octave", "thesis"):
        raise ValueError(f"relation must be 'free', 'octave' or 'thesis', got {relation!r}")
    if not (sigma > 0):
        raise ValueError(f"sigma must be > 0 px, got {sigma}")
    if relation == "free":
        if not (lambd > 0):
            raise ValueError(f"lambd must be > 0 px, got {lambd}")
        lam = float(lambd)
    else:
        lam = _gabor.lambda_from_sigma(sigma, relation)
    img, t = load_sample(image)
    ksize = 2 * int(math.ceil(3 * sigma)) + 1
    re = _gabor.gabor_kernel(theta_deg, sigma, lam, ksize=ksize, part="real")
    im = _gabor.gabor_kernel(theta_deg, sigma, lam, ksize=ksize, part="imag")
    resp = _gabor.gabor_filter(img, theta_deg, sigma, lam, ksize=ksize, method="fft")
    pos = np.maximum(resp, 0)
    fig = new_figure(figsize=(11, 3.5), layout="constrained")
    axs = fig.subplots(1, 3, width_ratios=[1, 1, 1.6])
    axs[0].imshow(re, cmap="RdBu_r", vmin=-1, vmax=1)
    axs[0].set_title("Re{g}", fontsize=11)
    axs[1].imshow(im, cmap="RdBu_r", vmin=-1, vmax=1)
    axs[1].set_title("Im{g} (the line filter)", fontsize=11)
    axs[2].imshow(_display(pos, step), cmap="gray")
    if t.needle:
        c = line_contrast(resp, t.entry, t.tip, lam)
        good = _gabor.theta_from_angle(t.angle_deg)
        axs[2].set_title(f"I_g (positive part), shaft contrast {c:.1f}\n"
                         f"needle at {t.angle_deg:.0f} deg: best theta = {good:.0f} deg", fontsize=11)
    else:
        axs[2].set_title("I_g (positive part), no needle in this image", fontsize=11)
    for ax in axs:
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(f"{image}: sigma = {sigma:.1f} px, lambda = {lam:.1f} px ({relation}), "
                 f"theta = {theta_deg:.0f} deg, kernel {ksize} x {ksize} px", fontsize=11)
    return fig


def make_gabor_explorer(image: str = "agar_L35_01.png") -> Explorer:
    """Sliders for sigma, lambda, theta, the relation and the image, bound to :func:`render_gabor`."""
    import ipywidgets as w

    style = {"description_width": "110px"}
    controls = {
        "sigma": w.FloatSlider(value=13.1, min=2.0, max=45.0, step=0.5, description="sigma (px)",
                               style=style, continuous_update=False),
        "lambd": w.FloatSlider(value=23.3, min=3.0, max=60.0, step=0.5, description="lambda (px)",
                               style=style, continuous_update=False),
        "theta_deg": w.FloatSlider(value=125.0, min=0.0, max=360.0, step=1.0,
                                   description="theta (deg)", style=style, continuous_update=False),
        "relation": w.Dropdown(options=list(RELATION_OPTIONS), value="free", description="relation",
                               style=style),
        "image": w.Dropdown(options=sample_names(), value=image, description="image", style=style),
    }
    return Explorer(render=render_gabor, controls=controls)


# --------------------------------------------------------------------------- exercises

#: Exercise 1: the (theta_deg, sigma, lambd, radius) sets on which the student's kernel is compared.
EX1_CASES = ((90.0, 13.1, 23.3, 20), (125.0, 13.1, 23.3, 20), (230.0, 6.0, 10.0, 12), (157.5, 9.0, 30.0, 15))
#: Exercise 1: the sample images filtered with the student's kernel (theta from their truth).
EX1_IMAGES = ("agar_L35_01.png", "water_R140_01.png", "gelatin_L25_01.png")
#: Exercise 2: the needle angle (deg, conventions C3) for which the student picks theta.
EX2_ANGLE_DEG = 140.0
#: Exercise 3: the relations compared with needleloc.evaluate on the sample set.
EX3_RELATIONS = ("octave", "thesis")


def _pair(answer):
    try:
        a, b = answer
        return float(a), float(b)
    except (TypeError, ValueError):
        return None


def _kernel_variants(theta_deg, sigma, lambd, radius):
    """What the usual slips give, name -> (kernel, why)."""
    ks = 2 * radius + 1

    def k(th=theta_deg, s=sigma, lam=lambd, part="imag"):
        return _gabor.gabor_kernel(th, s, lam, ksize=ks, part=part)

    r = radius
    y, x = np.mgrid[-r:r + 1, -r:r + 1].astype(float)
    th = float(theta_deg)                          # degrees fed to cos/sin
    xp = x * np.cos(th) + y * np.sin(th)
    deg = np.exp(-(x * x + y * y) / (2 * sigma * sigma)) * np.sin(2 * np.pi * xp / lambd)
    return {
        "real": (k(part="real"), "that is the real (even) part, cos(2 pi x'/lambda): eq. (12) uses the "
                                 "imaginary part, sin(2 pi x'/lambda)"),
        "minus_theta": (k(th=-theta_deg), "that is the kernel at -theta: x' = x cos(theta) + y sin(theta) "
                                          "with y down (check the sign of the y sin(theta) term)"),
        "transposed": (k().T, "your kernel is transposed: element [r, c] is g at x = c - radius "
                              "(column), y = r - radius (row)"),
        "degrees": (deg, "cos and sin take radians: convert theta with np.radians"),
        "swapped": (k(s=lambd, lam=sigma), "sigma and lambda are swapped: sigma is the envelope's "
                                           "width, lambda the carrier's wavelength"),
        "no_2pi": (k(lam=2 * np.pi * lambd), "the carrier is sin(2 pi x' / lambda): the 2 pi is missing"),
        "sign": (-k(), "the sign is flipped: Im{g} = +exp(...) sin(2 pi x'/lambda)"),
    }


def _slip_everywhere(my_kernel, name) -> bool:
    """Whether ``my_kernel`` equals the slip ``name`` on every case of :data:`EX1_CASES`."""
    try:
        return all(np.allclose(np.asarray(my_kernel(*c), dtype=float), _kernel_variants(*c)[name][0],
                               atol=1e-6) for c in EX1_CASES)
    except Exception:
        return False


def check_3_1(my_kernel) -> Check:
    """Exercise 1: the student's ``my_kernel(theta_deg, sigma, lambd, radius)`` against the library.

    The function must return Im{g} of eqs. (8)-(11) on the grid ``x, y =
    -radius..radius`` (element ``[r, c]`` at ``x = c - radius``, ``y = r -
    radius``), as :func:`needleloc.gabor.gabor_kernel` does with ``ksize = 2
    radius + 1``. It is compared on :data:`EX1_CASES`; then the sample images
    :data:`EX1_IMAGES` are filtered with it (a true convolution, as eq. 12)
    and the shaft contrast compared with the library's
    :func:`needleloc.gabor.gabor_filter`.
    """
    if not_answered(my_kernel):
        return Check(False, "no answer yet: write my_kernel(theta_deg, sigma, lambd, radius) and "
                            "set answer_1 = my_kernel.")
    if not callable(my_kernel):
        return Check(False, f"answer_1 should be your function (my_kernel, without brackets), got "
                            f"{type(my_kernel).__name__}.")
    for theta, sigma, lambd, radius in EX1_CASES:
        try:
            got = np.asarray(my_kernel(theta, sigma, lambd, radius), dtype=float)
        except Exception as e:   # the student's code: say what broke
            return Check(False, f"my_kernel({theta}, {sigma}, {lambd}, {radius}) raised "
                                f"{type(e).__name__}: {e}")
        ks = 2 * radius + 1
        if got.shape != (ks, ks):
            return Check(False, f"my_kernel(..., radius={radius}) has shape {got.shape}; expected "
                                f"({ks}, {ks}): x and y run from -radius to radius.")
        ref = _gabor.gabor_kernel(theta, sigma, lambd, ksize=ks)
        if np.allclose(got, ref, atol=1e-6):
            continue
        # the slips this kernel matches; those that match on every parameter set first
        # (at theta = 90 a flipped sign and -theta give the same kernel)
        hits = [(n, why) for n, (alt, why) in _kernel_variants(theta, sigma, lambd, radius).items()
                if np.allclose(got, alt, atol=1e-6)]
        for n, why in sorted(hits, key=lambda h: not _slip_everywhere(my_kernel, h[0])):
            return Check(False, f"theta = {theta:g}, sigma = {sigma:g}, lambda = {lambd:g}: {why}.")
        worst = float(np.abs(got - ref).max())
        return Check(False, f"theta = {theta:g}, sigma = {sigma:g}, lambda = {lambd:g}: your kernel "
                            f"differs from Im{{g}} by up to {worst:.3g} (the kernel's largest value is "
                            f"{float(np.abs(ref).max()):.3g}); compare the two with show_kernel.")
    import cv2

    lines = []
    for name in EX1_IMAGES:
        img, t = load_sample(name)
        theta = float(_gabor.theta_from_angle(t.angle_deg))
        sigma, lambd = _gabor.default_gabor_params(PIXEL_MM)
        k = np.asarray(my_kernel(theta, sigma, lambd, int(math.ceil(3 * sigma))), dtype=np.float32)
        mine = cv2.filter2D(img.astype(np.float32), cv2.CV_32F, np.ascontiguousarray(k[::-1, ::-1]),
                            borderType=cv2.BORDER_REFLECT)
        ref = _gabor.gabor_filter(img, theta, sigma, lambd)
        c_mine = line_contrast(mine, t.entry, t.tip, lambd)
        c_ref = line_contrast(ref, t.entry, t.tip, lambd)
        if abs(c_mine - c_ref) > 1e-3 * max(1.0, abs(c_ref)):
            return Check(False, f"on {name} your kernel gives a shaft contrast {c_mine:.3f}, the "
                                f"library {c_ref:.3f}.")
        lines.append(f"{name} {c_mine:.1f}")
    return Check(True, f"your kernel equals Im{{g}} on all {len(EX1_CASES)} parameter sets, and "
                       f"filtering with it gives the library's shaft contrast ({', '.join(lines)}). "
                       "Eq. (12) is a convolution: the kernel is flipped before cv2.filter2D, which "
                       "correlates.")


def check_3_2(answer) -> Check:
    """Exercise 2: theta (deg, in [90, 270)) for a needle at angle_deg = 140 (entering top right).

    Reference by hand: the stripes of Im{g} run along theta + 90, so
    ``theta = angle_deg + 90 = 230`` deg (eq. 13 corrected, errata E8).
    """
    if not_answered(answer):
        return Check(False, "no answer yet: set answer_2 to the Gabor orientation theta in degrees.")
    try:
        a = float(answer)
    except (TypeError, ValueError):
        return Check(False, f"theta should be a number of degrees, got {answer!r}.")
    if not math.isfinite(a):
        return Check(False, f"theta = {a} is not a finite number.")
    ang = EX2_ANGLE_DEG
    ref = ang + 90.0
    if abs(a - ref) <= 0.5:
        return Check(True, f"theta = {ref:.0f} deg: Im{{g}} varies along x' (direction theta), so its "
                           f"stripes, and the lines it enhances, run along theta - 90 = {ang:.0f} deg.")
    if abs(a - math.radians(ref)) <= 0.01:
        return Check(False, "that looks like radians: give theta in degrees.")
    if abs((a - ref + 180.0) % 360.0 - 180.0) <= 0.5:
        return Check(False, f"theta = {a:g} deg is the same orientation as {ref:.0f} deg (they differ "
                            f"by a multiple of 360), so it enhances the needle; give it in the "
                            f"toolkit's range [90, 270): {ref:.0f}.")
    if abs(((a - ref) % 360.0) - 180.0) <= 0.5:
        return Check(False, f"theta = {a:g} is theta + 180: the same stripes but Im{{g}} changes sign "
                            "(it is odd), so the needle comes out negative and the positive lobe moves "
                            f"to the other side of the shaft. The toolkit's range is [90, 270): {ref:.0f}.")
    if abs(a - ang) <= 0.5:
        return Check(False, f"theta is the direction of x', and Im{{g}} varies along x': with theta = "
                            f"angle_deg the stripes run across the needle, along {(ang - 90) % 180:.0f} deg. "
                            "Add 90 deg.")
    lit = 225.0 + abs(math.degrees(math.atan(math.tan(math.radians(ang))))) - 45.0
    if abs(a - lit) <= 0.5:
        return Check(False, f"{lit:.0f} deg is eq. 13 as printed with alpha = 225: it assumes rows grow "
                            "upward and is wrong for a needle entering on the right (errata E8); "
                            "the corrected form is theta = angle_deg + 90.")
    if abs(a - (180.0 - ang + 90.0)) <= 0.5 or abs(a - (180.0 - ang)) <= 0.5:
        return Check(False, f"you mirrored the angle (y up): in image coordinates rows grow downward and "
                            f"the needle's angle_deg = {ang:.0f} deg is already atan2(dy, dx) mod 180.")
    return Check(False, f"theta = {a:g} deg enhances lines at {(a - 90) % 180:.0f} deg; the needle lies at "
                        f"{ang:.0f} deg (the stripes of Im{{g}} run along theta - 90).")


@functools.lru_cache(maxsize=4)
def _tip_rms_mm(relation: str) -> float:
    from needleloc.locate import locate
    from needleloc.settings import GaborSettings, LocalizerSettings

    settings = LocalizerSettings(gabor=GaborSettings(relation=relation))
    rep = _evaluate.evaluate(_truth_set(), locate_fn=lambda im, **kw: locate(im, settings=settings, **kw))
    return float(rep.metrics()["tip_rms_mm"])


def check_3_3(answer) -> Check:
    """Exercise 3: RMS tip error (mm) on the sample set, ``(octave, thesis)`` relation.

    The reference is measured here the same way: :func:`needleloc.evaluate.evaluate`
    on ``data/samples/truth.json`` with ``LocalizerSettings(gabor=GaborSettings(relation=...))``.
    """
    if not_answered(answer):
        return Check(False, "no answer yet: set answer_3 = (tip_rms_octave, tip_rms_thesis) in mm.")
    pair = _pair(answer)
    if pair is None:
        return Check(False, f"give two numbers, (tip_rms_octave, tip_rms_thesis) in mm, got {answer!r}.")
    ro, rt = (_tip_rms_mm(r) for r in EX3_RELATIONS)
    a, b = pair

    def near(x, y):
        return abs(x - y) <= max(0.01, 0.02 * abs(y))

    if near(a, ro) and near(b, rt):
        return Check(True, f"octave {ro:.2f} mm, thesis {rt:.2f} mm: with eq. (9) as printed the "
                           f"kernel is {rt / ro:.1f} times worse at the tip. Its envelope holds many "
                           "stripes, so the response runs on past the shaft's end and along speckle, "
                           "and the tip stage stops in the wrong place.")
    if near(a, rt) and near(b, ro):
        return Check(False, "the two are swapped: the first number is the octave relation (the default).")
    if near(a, ro / PIXEL_MM) or near(b, rt / PIXEL_MM):
        return Check(False, "those look like pixels: the report's tip_rms_mm is in mm "
                            f"({PIXEL_MM} mm per px).")
    return Check(False, f"({a:.3g}, {b:.3g}) mm is not what evaluate reports: run "
                        "evaluate(truth, locate_fn=...) once per relation and read "
                        "report.metrics()['tip_rms_mm'].")
