"""Fit the needle score (``needleloc/data/score_model.json``) to its training set.

A data script (not part of the ``needleloc`` package). The training set is
written down here and nowhere else:

* ``data/samples`` -- the 33 PyMUST sample frames (28 needles, 5 without);
* ``data/hybrid/dev`` -- 66 synthetic needles in 22 real frames, and the 22
  frames themselves (``data/generate_hybrid.py``);
* ``data/realistic/*_dev`` -- the PyMUST development sets (linear, convex,
  artefacts; ``data/generate_realistic.py``), where present;
* ``SYNTH_FRAMES`` synthetic scenes of :func:`scenes.synthetic_scene` drawn
  with seed ``SYNTH_SEED``.

(``data/hybrid`` is made by ``make hybrid``.)

Never used here: ``data/hybrid/eval``, ``data/realistic/*_eval`` and the
real frames of ``data/real`` -- the evaluation sets.

For every frame the localizer's own first two stages (``prepare``,
``find_hypotheses``) give the candidates, their evidence and whether each is
eligible (``needleloc.hypotheses.candidate_eligible``: a ridge, long enough,
not a layer across the region); only eligible candidates are fitted, as only
they are scored. A candidate is *the needle* when its angle is within 6 deg
of the truth, its midpoint within max(12 px, 2 % of the frame's diagonal) of
the true axis, and at least half of it overlaps the true shaft.

The model is an additive conditional logit with a "no needle" choice (see
:mod:`needleloc.score`): each feature, clipped to the 5-95 % range of the
training candidates (``CLIP_QUANTILES``: no single extreme value decides a
frame), enters through a piecewise-linear curve with hinges at its quartiles,
and each curve may only rise or only fall where ``MONOTONE`` says so (what is
known of needles before any fit: a stronger ridge, a cleaner stop, a
straighter, thinner, brighter, longer segment is more needle-like; a bending,
branching, layered, cluttered or shadowing one less; only the angle is free).
Fitted by maximum likelihood with an L2 penalty ``L2`` on the weights
(L-BFGS-B; the monotone curves as sign bounds on the slopes between knots).
Frame weights: the real frames without a needle (the hybrid backgrounds)
``REAL_NEGATIVE_WEIGHT``, being the hard negatives that synthetic scenes lack;
the synthetic scenes ``SET_WEIGHT["synth"]``, many and simple, so that they do
not outweigh the frames that look like real scanners'. Needle frames in which
no eligible candidate is the needle (the candidate stage missed it) are left
out of the fit -- they cannot teach the score anything -- and counted.

Outputs: ``needleloc/data/score_model.json`` (weights, transforms,
standardisation and, in ``meta``, the training sets, counts and the
separation measured on them) and ``data/training/features.csv`` (one row per
candidate: frame, set, label, features), from which the fit can be redone
without images (``--from-table``).

How well it carries over: ``--cv`` holds each training set out in turn, fits
on the others and scores the held-out set as the localizer would
(:func:`cross_validate`). Sets are held out whole, since the hybrid frames
share their real backgrounds and a realistic set its generator's settings.
It is what ``L2`` = 10 rests on. Summed over the five sets that are not synthetic
(166 needle frames, 45 without), L2 = 1 / 3 / 10 / 30 / 100 gives 141 / 143 /
141 / 134 / 119 needles found on the needle held out, 7 / 7 / 5 / 4 / 1 found
on another line, and 15 / 12 / 8 / 6 / 1 false detections. 10 removes four
of the 12 false detections at 2 needles; stronger penalties lose needles
faster than they remove false detections. The threshold 0.5 on the line's
probability (a needle more likely than not) stands on it too: held out, 0.4 /
0.45 / 0.5 / 0.55 find 147 / 143 / 141 / 134 needles, 8 / 5 / 5 / 3 on
another line, with 12 / 9 / 8 / 7 false detections.

Usage::

    .venv/bin/python data/fit_score.py              # features + fit (~1 min)
    .venv/bin/python data/fit_score.py --from-table # refit from the CSV
    .venv/bin/python data/fit_score.py --cv         # leave one set out (seconds)
"""

from __future__ import annotations

import argparse
import csv
import datetime
import json
import math
import sys
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(ROOT))

from scenes import SCENE_VERSION, synthetic_scene  # noqa: E402

from needleloc.candidates import LineCandidate, angle_diff_deg  # noqa: E402
from needleloc.evaluate import load_truth  # noqa: E402
from needleloc.evidence import FEATURE_NAMES  # noqa: E402
from needleloc.hypotheses import Hypotheses, find_hypotheses, line_tolerance_px  # noqa: E402
from needleloc.io import read_image  # noqa: E402
from needleloc.preprocess import prepare  # noqa: E402
from needleloc.score import DEFAULT_MODEL_PATH, ScoreModel, hinge_basis, transform_features  # noqa: E402

SYNTH_FRAMES = 300
SYNTH_SEED = 4242
#: L2 penalty on the standardised weights; leaving one set out supports it (module docstring)
L2 = 10.0
#: each (transformed) feature is clipped to these quantiles of the training candidates: a
#: value beyond them weighs as much as the quantile, so no single extreme feature (a line
#: at an angle nothing else in the frame has, an exceptional contrast) decides a frame
CLIP_QUANTILES = (0.05, 0.95)
#: per feature, where it differs: ``layering`` is evidence against a line that runs with the
#: frame's tissue layers; less of it than in a typical frame is no evidence for a needle (a
#: frame without layers says nothing), so everything below its median counts as the median
CLIP_QUANTILES_BY_FEATURE = {"layering": (0.5, 0.95)}
#: quantiles of each transformed feature where the hinges of the additive model sit
KNOT_QUANTILES = (0.25, 0.5, 0.75)
#: real frames without a needle (the hybrid backgrounds) count this many times: they are
#: the hard negatives the synthetic scenes lack
REAL_NEGATIVE_WEIGHT = 5.0
#: weight of every frame of a set (others 1): the synthetic scenes are many and simple, and
#: must not outweigh the frames that look like real scanners'
SET_WEIGHT = {"synth": 0.5}
#: evidence fields the model leaves out (none)
UNUSED = ()
TABLE = HERE / "training" / "features.csv"
TRUTH_SETS = ["samples/truth.json", "hybrid/dev/truth.json", "realistic/linear_dev/truth.json",
              "realistic/convex_dev/truth.json", "realistic/artefacts_dev/truth.json"]
#: the direction in which each feature's curve may only go (+1 rising, -1 falling, 0 free):
#: what is known of needles before any fit -- a stronger ridge, a cleaner stop, a straighter,
#: thinner, brighter, longer segment is more needle-like; a bending, branching, layered or
#: cluttered one is less. A monotone curve cannot learn the accidents of the training set
#: (a dip of the score at some contrast where the training frames happened to hold a
#: membrane), which is what lets it carry over to frames it has not seen.
MONOTONE = {"contrast_min": 1, "symmetry": 1, "tip_drop": 1, "tip_margin": 1, "straightness": 1,
            "curvature": -1, "aspect": 1, "end_branch": -1, "clutter_above": -1, "layering": -1, "shadow_below": -1,
            "brightness": 1, "length": 1, "steepness": 0}
#: heavy-tailed strengths get log1p, signed contrasts a signed log1p
TRANSFORMS = {"contrast_min": "slog", "tip_drop": "slog", "clutter_above": "log",
              "curvature": "log", "aspect": "log", "end_branch": "log"}


def is_needle(cand, entry, tip, shape) -> bool:
    """The labelling rule of the module docstring."""
    e, t = np.asarray(entry, float), np.asarray(tip, float)
    d = t - e
    L = float(np.hypot(*d))
    if L < 1:
        return False
    u = d / L
    if angle_diff_deg(cand.angle_deg, math.degrees(math.atan2(d[1], d[0])) % 180.0) > 6.0:
        return False
    nrm = np.array([-u[1], u[0]])
    tol = line_tolerance_px(shape)
    if abs(float((0.5 * (cand.start + cand.end) - e) @ nrm)) > tol:
        return False
    s0, s1 = sorted((float((cand.start - e) @ u), float((cand.end - e) @ u)))
    return max(0.0, min(s1, L) - max(s0, 0.0)) >= 0.5 * (s1 - s0)


def _zero_model() -> ScoreModel:
    d = len(FEATURE_NAMES)
    return ScoreModel(features=FEATURE_NAMES, transforms=tuple("raw" for _ in FEATURE_NAMES),
                      knots=tuple(() for _ in FEATURE_NAMES), clip=tuple((-np.inf, np.inf) for _ in FEATURE_NAMES),
                      mean=np.zeros(d), scale=np.ones(d), weights=np.zeros(d), intercept=0.0)


def frames():
    """(set, name, image, pixel_mm, entry, tip) of every training frame."""
    for rel in TRUTH_SETS:
        p = HERE / rel
        if not p.exists():
            print(f"  (not present: data/{rel})", file=sys.stderr)
            continue
        ts = load_truth(p)
        set_name = rel.split("/truth.json")[0]
        for t in ts:
            px = t.pixel_mm if t.pixel_mm is not None else ts.pixel_mm
            yield set_name, t.image, read_image(t.path), px, t.entry if t.needle else None, t.tip
    rng = np.random.default_rng(SYNTH_SEED)
    for i in range(SYNTH_FRAMES):
        im, has = synthetic_scene(rng)
        yield "synth", f"synth_{i:03d}", im.image, 0.06, im.truth.entry if has else None, im.truth.tip


#: the candidate's segment in the table (px; ``line_tol`` = :func:`needleloc.hypotheses.line_tolerance_px`
#: of its frame): the report pools the candidates on one line as the localizer does
GEOMETRY = ("x0", "y0", "x1", "y1", "angle_deg", "line_tol")


def _geometry(c, tol) -> dict:
    return dict(x0=float(c.start[0]), y0=float(c.start[1]), x1=float(c.end[0]), y1=float(c.end[1]),
                angle_deg=float(c.angle_deg), line_tol=float(tol))


def _candidate(r) -> LineCandidate:
    return LineCandidate(start=np.array([r["x0"], r["y0"]]), end=np.array([r["x1"], r["y1"]]),
                         angle_deg=r["angle_deg"], votes=0.0, gain=0.0, scale=0)


def frame_rows(set_name, name, img, px, entry, tip) -> list[dict]:
    """The table's rows of one frame (a row per candidate; one row with label -1 if it has none)."""
    rows = []
    fr = prepare(img, px)
    hyp = find_hypotheses(fr, model=_zero_model())
    has = entry is not None and tip is not None
    for c, ev, why in zip(hyp.candidates, hyp.evidence, hyp.eligible):
        lab = int(has and is_needle(c, entry, tip, img.shape))
        rows.append(dict(set=set_name, frame=f"{set_name}/{name}", has_needle=int(has), label=lab,
                         eligible=int(not why), **_geometry(c, hyp.line_tol_px),
                         **{f: float("nan") if ev is None else float(getattr(ev, f)) for f in FEATURE_NAMES}))
    if not hyp.candidates:
        rows.append(dict(set=set_name, frame=f"{set_name}/{name}", has_needle=int(has), label=-1,
                         eligible=0, **{k: float("nan") for k in GEOMETRY},
                         **{f: float("nan") for f in FEATURE_NAMES}))
    return rows


def build_table() -> list[dict]:
    rows = []
    for k, fr in enumerate(frames()):
        rows += frame_rows(*fr)
        if (k + 1) % 50 == 0:
            print(f"  {k + 1} frames", file=sys.stderr)
    TABLE.parent.mkdir(parents=True, exist_ok=True)
    with TABLE.open("w", newline="") as fh:
        wr = csv.DictWriter(fh, fieldnames=list(rows[0]))
        wr.writeheader()
        for r in rows:
            wr.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    return rows


def read_table() -> list[dict]:
    with TABLE.open() as fh:
        out = []
        for r in csv.DictReader(fh):
            r = dict(r)
            for k in ("has_needle", "label", "eligible"):
                r[k] = int(r[k])
            for f in FEATURE_NAMES + GEOMETRY:
                r[f] = float(r[f])
            out.append(r)
    return out


def fit(rows: list[dict]):
    """Conditional logit with a null choice (module docstring) -> (ScoreModel, report dict)."""
    frames_all = sorted({r["frame"] for r in rows})
    by = {}
    for r in rows:
        by.setdefault(r["frame"], []).append(r)
    # ineligible candidates (no ridge, too short, crossing the region: needleloc.hypotheses.
    # candidate_eligible) never count
    ridge = {f: [r for r in by[f] if r["label"] >= 0 and r["eligible"]] for f in frames_all}
    usable = [f for f in frames_all if ridge[f] and
              (not by[f][0]["has_needle"] or any(r["label"] == 1 for r in ridge[f]))]
    sel = [r for f in usable for r in ridge[f]]
    feats = tuple(f for f in FEATURE_NAMES if f not in UNUSED)
    transforms = tuple(TRANSFORMS.get(f, "raw") for f in feats)
    X = transform_features(np.array([[r[f] for f in feats] for r in sel]), transforms)
    cq = [CLIP_QUANTILES_BY_FEATURE.get(f, CLIP_QUANTILES) for f in feats]
    clip = tuple((float(np.quantile(X[:, j], cq[j][0])), float(np.quantile(X[:, j], cq[j][1])))
                 for j in range(X.shape[1]))
    X = np.clip(X, [c[0] for c in clip], [c[1] for c in clip])
    knots = tuple(tuple(float(v) for v in np.quantile(X[:, j], KNOT_QUANTILES)) for j in range(X.shape[1]))
    B = hinge_basis(X, knots)
    mu, sd = B.mean(0), B.std(0) + 1e-9
    # fitted on segment ramps (min(x, k1), clip(x, k1, k2) - k1, ..., max(x, k3) - k3), whose
    # weights are the slopes of the curve between the knots: a monotone curve is a sign bound
    # on each of them (L-BFGS-B); the weights are converted back to the hinge basis after
    T = _ramp_matrix(knots)
    Rb = B @ T
    rmu, rsd = Rb.mean(0), Rb.std(0) + 1e-9
    Z = (Rb - rmu) / rsd
    bounds = [(None, None)]
    for j, f in enumerate(feats):
        sgn = MONOTONE.get(f, 0)
        bounds += [(0.0, None) if sgn > 0 else (None, 0.0) if sgn < 0 else (None, None)] * (1 + len(knots[j]))
    codes = np.searchsorted(np.array(usable), np.array([r["frame"] for r in sel]))
    y = np.array([r["label"] for r in sel], float)
    nF = len(usable)
    fw = np.array([(REAL_NEGATIVE_WEIGHT if (by[f][0]["set"].startswith("hybrid") and not by[f][0]["has_needle"])
                    else 1.0) * SET_WEIGHT.get(by[f][0]["set"], 1.0) for f in usable])

    def nll(beta):
        s = beta[0] + Z @ beta[1:]
        M = np.zeros(nF)
        np.maximum.at(M, codes, s)
        M = np.maximum(M, 0.0)
        e = np.exp(s - M[codes])
        den = np.exp(-M) + np.bincount(codes, weights=e, minlength=nF)
        num = np.bincount(codes, weights=y * e, minlength=nF)
        has = num > 0
        lp = np.where(has, np.log(np.where(has, num, 1.0)) + M, 0.0) - (M + np.log(den))
        p = e / den[codes]
        q = np.where(y > 0, e / np.where(num[codes] > 0, num[codes], 1.0), 0.0)
        g = (q - p) * fw[codes]
        grad = np.concatenate([[g.sum()], Z.T @ g])
        return -(fw * lp).sum() + L2 * float(beta[1:] @ beta[1:]), -grad + np.concatenate([[0.0], 2 * L2 * beta[1:]])

    res = minimize(nll, np.zeros(Z.shape[1] + 1), jac=True, method="L-BFGS-B", bounds=bounds,
                   options=dict(maxiter=5000))
    beta = res.x
    # ramp weights -> raw ramp coefficients -> raw hinge coefficients -> standardised hinge weights
    c_ramp = beta[1:] / rsd
    b_raw = float(beta[0] - c_ramp @ rmu)
    c_hinge = T @ c_ramp
    model = ScoreModel(features=feats, transforms=transforms, knots=knots, clip=clip, mean=mu, scale=sd,
                       weights=c_hinge * sd, intercept=b_raw + float(c_hinge @ mu))
    per_set = separation(model, rows)
    report = dict(converged=bool(res.success), nll=float(res.fun), n_frames=len(frames_all),
                  n_fitted_frames=nF, n_candidates=len(sel), per_set=per_set)
    return model, report


def separation(model: ScoreModel, rows: list[dict]) -> dict:
    """Per set of ``rows``: how ``model`` decides its frames, as the localizer would.

    For every frame: the best eligible candidate, and ``found`` when the probability of its
    line (:attr:`needleloc.hypotheses.Hypotheses.line_probability`) is at least 0.5. Counts
    per set: needle frames, found on the needle (``found_right``) or on another line
    (``found_wrong``), frames without a needle and those found all the same
    (``false_found``), and needle frames none of whose eligible candidates is the needle
    (``missed_by_candidates``: the candidate stage missed it).
    """
    by = {}
    for r in rows:
        by.setdefault(r["frame"], []).append(r)
    per_set = {}
    for f in sorted(by):
        rs = by[f]
        st = rs[0]["set"]
        d = per_set.setdefault(st, dict(needle=0, found_right=0, found_wrong=0, no_needle=0, false_found=0,
                                        missed_by_candidates=0))
        ok = [i for i, r in enumerate(rs) if r["label"] >= 0 and r["eligible"]]
        p = np.zeros(len(rs))
        found, i = False, None
        if ok:
            p[ok] = model.probabilities([_Row(rs[i]) for i in ok])
            i = int(np.argmax(p))
            if "x0" in rs[i]:
                # the localizer's decision: the probability of the best candidate's line
                hyp = Hypotheses(bank=(), candidates=tuple(_candidate(r) for r in rs), evidence=(None,) * len(rs),
                                 probabilities=p, line_tol_px=rs[i]["line_tol"])
                p_line = hyp.line_probability
            else:                                  # rows without geometry (a table of features only)
                p_line = float(p[i])
            found = p_line >= 0.5
        if rs[0]["has_needle"]:
            d["needle"] += 1
            if not any(rs[j]["label"] == 1 for j in ok):
                d["missed_by_candidates"] += 1
            if found and rs[i]["label"] == 1:
                d["found_right"] += 1
            elif found:
                d["found_wrong"] += 1
        else:
            d["no_needle"] += 1
            d["false_found"] += int(found)
    return per_set


def cross_validate(rows: list[dict]) -> dict:
    """Leave one set out: per training set, :func:`separation` on it of the model fitted on the others.

    What the score does on a kind of frame it was not fitted on -- the honest estimate
    of how it carries over, which the separation on the training sets (``meta`` of the
    model file) is not. Sets are held out whole: the hybrid frames share backgrounds, the
    frames of one realistic set a generator's settings.
    """
    out = {}
    for s in sorted({r["set"] for r in rows}):
        model, _ = fit([r for r in rows if r["set"] != s])
        out[s] = separation(model, [r for r in rows if r["set"] == s])[s]
    return out


def fitted_and_held_out(rows: list[dict]) -> tuple[dict, dict]:
    """(:func:`separation` of the model fitted on all sets, :func:`cross_validate`), per set."""
    return separation(fit(rows)[0], rows), cross_validate(rows)


def cv_table(rows: list[dict]) -> str:
    """:func:`fitted_and_held_out` as a Markdown table."""
    full, held = fitted_and_held_out(rows)
    lines = ["| set | needles | found on the needle: fitted on all / held out | found on another line "
             "| no needle | found all the same |", "|---|---|---|---|---|---|"]
    for s in sorted(held):
        a, h = full[s], held[s]
        lines.append(f"| {s} | {a['needle']} | {a['found_right']} / {h['found_right']} | "
                     f"{a['found_wrong']} / {h['found_wrong']} | {a['no_needle']} | "
                     f"{a['false_found']} / {h['false_found']} |")
    return "\n".join(lines)


def _ramp_matrix(knots) -> np.ndarray:
    """``T`` with ``hinge_basis(X) @ T`` = the segment ramps of every feature.

    For a feature with hinge columns ``x, h1, ..., hm`` (``h_i = max(0, x - k_i)``) the ramps
    are ``x - h1, h1 - h2, ..., h_{m-1} - h_m, h_m``: the part of ``x`` in each segment between
    the knots, so a ramp's weight is the slope of the curve there.
    """
    n = sum(1 + len(k) for k in knots)
    T = np.zeros((n, n))
    c = 0
    for ks in knots:
        m = len(ks)
        for i in range(m + 1):
            T[c + i, c + i] = 1.0
            if i < m:
                T[c + i + 1, c + i] = -1.0
        c += m + 1
    return T


class _Row:
    def __init__(self, r):
        self.__dict__.update({f: r[f] for f in FEATURE_NAMES})


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--from-table", action="store_true", help="refit from data/training/features.csv")
    ap.add_argument("--out", default=str(DEFAULT_MODEL_PATH), help="model JSON to write")
    ap.add_argument("--cv", action="store_true",
                    help="leave one training set out: print each set's separation by the model fitted on the "
                         "others next to the one fitted on all, from the table, and write no model (a few "
                         "seconds)")
    a = ap.parse_args(argv)
    if a.cv:
        print(cv_table(read_table()))
        return 0
    if not a.from_table:
        build_table()
    # always fitted from the written table: the shipped model is exactly the fit of the shipped
    # table (its values rounded to 6 digits), which the test suite checks
    rows = read_table()
    model, report = fit(rows)
    sets = sorted({r["set"] for r in rows})
    model = ScoreModel(features=model.features, transforms=model.transforms, knots=model.knots,
                       clip=model.clip, mean=model.mean, scale=model.scale, weights=model.weights, intercept=model.intercept,
                       meta=dict(fitted_by="data/fit_score.py", date=datetime.date.today().isoformat(),
                                 training_sets=sets, synth_frames=SYNTH_FRAMES, synth_seed=SYNTH_SEED,
                                 scene_version=SCENE_VERSION, l2=L2, knot_quantiles=list(KNOT_QUANTILES),
                                 real_negative_weight=REAL_NEGATIVE_WEIGHT, set_weight=SET_WEIGHT,
                                 clip_quantiles=list(CLIP_QUANTILES),
                                 clip_quantiles_by_feature=CLIP_QUANTILES_BY_FEATURE, monotone=MONOTONE, threshold=0.5, **report))
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(model.to_json(), indent=1) + "\n")
    print(json.dumps(report, indent=1))
    print(f"  {len(model.weights)} weights over {len(model.features)} features")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
