"""needleloc.score and needleloc.settings: the calibrated score model and the typed settings."""

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from needleloc.evidence import FEATURE_NAMES
from needleloc.score import DEFAULT_MODEL_PATH, ScoreModel, hinge_basis, load_model, transform_features
from needleloc.settings import (DEFAULT_SETTINGS, GaborSettings, Hints, LocalizerSettings, RansacSettings,
                                ScoreSettings, ThresholdSettings, TipSettings, resolve_scale)


class _Ev:
    def __init__(self, **kw):
        for f in FEATURE_NAMES:
            setattr(self, f, kw.get(f, 0.0))


def _model(weights_by_feature, intercept=0.0):
    d = len(FEATURE_NAMES)
    w = np.array([weights_by_feature.get(f, 0.0) for f in FEATURE_NAMES])
    return ScoreModel(features=FEATURE_NAMES, transforms=("raw",) * d, knots=((),) * d,
                      clip=((-np.inf, np.inf),) * d, mean=np.zeros(d), scale=np.ones(d), weights=w,
                      intercept=intercept)


def test_conditional_logit_with_a_null_choice():
    m = _model({"contrast_min": 1.0})
    ev = [_Ev(contrast_min=2.0), _Ev(contrast_min=0.0)]
    p = m.probabilities(ev)
    # independent reference: exp(s_i) / (1 + sum exp(s_j)), s = (2, 0)
    den = 1 + math.e ** 2 + 1
    np.testing.assert_allclose(p, [math.e ** 2 / den, 1 / den])
    assert p.sum() < 1                                   # the rest is "no needle"
    assert m.probabilities([]).shape == (0,)
    # huge logits do not overflow
    big = _model({"contrast_min": 1000.0})
    p = big.probabilities([_Ev(contrast_min=5.0)])
    assert np.isfinite(p).all() and p[0] == pytest.approx(1.0)


def test_features_are_clipped_to_the_training_range():
    d = len(FEATURE_NAMES)
    w = np.array([1.0 if f == "length" else 0.0 for f in FEATURE_NAMES])
    m = ScoreModel(features=FEATURE_NAMES, transforms=("raw",) * d, knots=((),) * d,
                   clip=((0.0, 0.5),) * d, mean=np.zeros(d), scale=np.ones(d), weights=w, intercept=0.0)
    # beyond the range the model saw, a feature counts as at its edge: no extrapolation
    np.testing.assert_allclose(m.logits([_Ev(length=0.9)]), m.logits([_Ev(length=0.5)]))
    assert m.logits([_Ev(length=0.2)])[0] == pytest.approx(0.2)


def test_transforms_and_hinges():
    X = np.array([[-3.0, 4.0, 9.0]])
    out = transform_features(X, ("slog", "log", "raw"))
    np.testing.assert_allclose(out, [[-math.log1p(3.0), math.log1p(4.0), 9.0]])
    with pytest.raises(ValueError, match="transform"):
        transform_features(X, ("cube", "raw", "raw"))
    B = hinge_basis(np.array([[1.0], [3.0]]), ((0.0, 2.0),))
    np.testing.assert_allclose(B, [[1, 1, 0], [3, 3, 1]])


def test_json_round_trip_and_validation(tmp_path):
    d = len(FEATURE_NAMES)
    m = ScoreModel(features=FEATURE_NAMES, transforms=("raw",) * d, knots=((0.5,),) * d,
                   clip=((-1.0, 3.0),) * d, mean=np.arange(2 * d, dtype=float), scale=np.ones(2 * d), weights=np.linspace(-1, 1, 2 * d),
                   intercept=-0.3, meta={"fitted_by": "test"})
    p = tmp_path / "m.json"
    p.write_text(json.dumps(m.to_json()))
    m2 = load_model(p)
    ev = [_Ev(contrast_min=1.0, tip_margin=4.0), _Ev(length=0.3)]
    np.testing.assert_allclose(m.logits(ev), m2.logits(ev))
    assert m2.meta == {"fitted_by": "test"}
    with pytest.raises(ValueError, match="unknown feature"):
        ScoreModel(features=("nope",), transforms=("raw",), knots=((),), clip=((0, 1),), mean=np.zeros(1),
                   scale=np.ones(1), weights=np.zeros(1), intercept=0.0)
    with pytest.raises(ValueError, match="basis columns"):
        ScoreModel(features=FEATURE_NAMES, transforms=("raw",) * d, knots=((1.0,),) * d,
                   clip=((0, 1),) * d, mean=np.zeros(d), scale=np.ones(d), weights=np.zeros(d), intercept=0.0)
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_model(bad)
    with pytest.raises(ValueError, match="cannot read"):
        load_model(tmp_path / "missing.json")


def test_the_shipped_model_says_what_it_was_fitted_on():
    m = load_model()
    assert DEFAULT_MODEL_PATH.is_file()
    assert set(m.features) <= set(FEATURE_NAMES)
    meta = m.meta
    assert meta["fitted_by"] == "data/fit_score.py"
    assert "samples" in meta["training_sets"] and "hybrid/dev" in meta["training_sets"]
    # never fitted on the evaluation sets
    assert not any("eval" in s or s.startswith("real/") for s in meta["training_sets"])
    assert meta["converged"]


def test_settings_validate_and_replace():
    s = replace(DEFAULT_SETTINGS, threshold=ThresholdSettings(kind="otsu"))
    assert isinstance(s, LocalizerSettings) and s.threshold.kind == "otsu"
    with pytest.raises(ValueError, match="kind"):
        ThresholdSettings(kind="magic")
    with pytest.raises(ValueError, match="median_grid_step"):
        ThresholdSettings(median_grid_step=0)
    with pytest.raises(ValueError, match="relation"):
        GaborSettings(relation="x")
    with pytest.raises(ValueError, match="sigma_px"):
        GaborSettings(sigma_px=-1)
    with pytest.raises(ValueError, match="angle_tol_deg"):
        RansacSettings(angle_tol_deg=0)
    with pytest.raises(ValueError, match="threshold"):
        ScoreSettings(threshold=1.5)
    with pytest.raises(ValueError, match="roi_thickness_px"):
        TipSettings(roi_thickness_px=float("nan"))
    with pytest.raises(TypeError, match="gabor"):
        LocalizerSettings(gabor=ThresholdSettings())


def test_scale_from_pixel_spacing():
    sc = resolve_scale(0.06)
    # 22G = 0.7 mm at 0.06 mm/px: shaft 11.67 px, lambda 23.3 px, sigma = 0.56 lambda
    assert sc.shaft_px == pytest.approx(0.7 / 0.06, rel=1e-9)
    assert sc.lambd == pytest.approx(2 * 0.7 / 0.06) and sc.sigma == pytest.approx(0.56 * sc.lambd)
    assert sc.min_length == pytest.approx(4.0 / 0.06)
    assert resolve_scale(None).pixel_mm == 0.06
    thick = resolve_scale(0.06, replace(DEFAULT_SETTINGS, gabor=GaborSettings(needle_diameter_mm=1.27)))
    assert thick.shaft_px == pytest.approx(1.27 / 0.06)


def test_hints_angle_ranges():
    assert Hints().angle_range() is None and Hints().empty
    assert Hints(entry="left").angle_range() == (0.5, 89.5)
    lo, hi = Hints(entry="right", angle_range_deg=(120, 200)).angle_range()   # 200 -> 20: wraps
    assert lo == pytest.approx(120.0) and hi == pytest.approx(179.5)
    lo, hi = Hints(prior_axis=[[0, 0], [100, 100]], prior_tol_deg=4).angle_range()
    assert lo == pytest.approx(41.0) and hi == pytest.approx(49.0)
    lo, hi = Hints(angle_range_deg=(170, 10), prior_axis=[[0, 0], [100, 2]]).angle_range()
    # prior 1.15 deg +- 5 (176.15 .. 6.15) inside 170 .. 10, on the 0.1-deg grid
    assert (lo, hi) == (pytest.approx(176.2, abs=0.11), pytest.approx(6.1, abs=0.11))
    with pytest.raises(ValueError, match="do not overlap"):
        Hints(entry="left", angle_range_deg=(100, 110)).angle_range()
    with pytest.raises(ValueError, match="entry"):
        Hints(entry="top")
    with pytest.raises(ValueError, match="angle_range_deg"):
        Hints(angle_range_deg=(1, "x"))
    with pytest.raises(ValueError, match="prior_axis"):
        Hints(prior_axis=[[1, 1], [1, 1]])


def test_hints_regions_of_interest():
    m = Hints(roi=(10, 20, 30, 40)).roi_mask((100, 200), 5.0)
    ys, xs = np.nonzero(m)
    assert (xs.min(), xs.max(), ys.min(), ys.max()) == (10, 30, 20, 40)
    band = Hints(prior_axis=[[0, 50], [199, 50]], prior_band_px=6).roi_mask((100, 200), 5.0)
    assert band[44:57].all() and not band[:43].any() and not band[58:].any()
    with pytest.raises(ValueError, match="outside"):
        Hints(roi=(500, 500, 600, 600)).roi_mask((100, 200), 5.0)
    with pytest.raises(ValueError, match="x1 > x0"):
        Hints(roi=(30, 20, 10, 40)).roi_mask((100, 200), 5.0)
    with pytest.raises(ValueError, match="shape"):
        Hints(roi=np.ones((5, 5), bool)).roi_mask((100, 200), 5.0)


# ----------------------------------------------------------------------------- the fit
def _fit_script():
    import importlib.util
    import sys
    path = DEFAULT_MODEL_PATH.parents[2] / "data" / "fit_score.py"
    spec = importlib.util.spec_from_file_location("fit_score", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("fit_score", mod)
    spec.loader.exec_module(mod)
    return mod


def _curve(model, feature, n=41):
    """The logit of one candidate as ``feature`` sweeps its clip range, the others at their
    clip midpoints (an additive model: the shape is the same whatever the others are)."""
    j = model.features.index(feature)
    mids = {f: 0.5 * (c[0] + c[1]) for f, c in zip(model.features, model.clip)}
    lo, hi = model.clip[j]
    xs = np.linspace(lo, hi, n)
    out = []
    for x in xs:
        kw = dict(mids)
        kw[feature] = x
        t = model.transforms[j]
        # invert the transform so that the model sees the transformed value x
        raw = {"raw": x, "log": math.expm1(x), "slog": math.copysign(math.expm1(abs(x)), x)}[t]
        kw[feature] = raw
        for f, tt in zip(model.features, model.transforms):
            if f != feature:
                v = kw[f]
                kw[f] = {"raw": v, "log": math.expm1(v), "slog": math.copysign(math.expm1(abs(v)), v)}[tt]
        out.append(float(model.logits([_Ev(**kw)])[0]))
    return np.array(out)


def test_the_shipped_curves_go_the_way_the_fit_allows():
    fs = _fit_script()
    m = load_model()
    for f in m.features:
        sgn = fs.MONOTONE.get(f, 0)
        if sgn == 0:
            continue
        d = np.diff(_curve(m, f))
        assert (sgn * d >= -1e-9).all(), f


def test_the_shipped_model_is_the_fit_of_the_shipped_table():
    # the weights are data: refitting the committed training table with the committed script
    # gives the shipped model
    fs = _fit_script()
    model, report = fs.fit(fs.read_table())
    m = load_model()
    assert model.features == m.features
    # the knots are quantiles of log1p'd features: another CPU's vector code may round
    # log1p's last bit differently (seen: curvature's median knot 1 ulp apart)
    for k_fit, k_shipped in zip(model.knots, m.knots):
        np.testing.assert_allclose(k_fit, k_shipped, rtol=1e-12, atol=0)
    np.testing.assert_allclose(model.weights, m.weights, rtol=1e-6, atol=1e-6)
    assert model.intercept == pytest.approx(m.intercept, abs=1e-6)
    assert report["per_set"] == m.meta["per_set"]


def test_the_fit_learns_a_separating_feature_and_keeps_its_direction():
    fs = _fit_script()
    rng = np.random.default_rng(0)
    rows = []
    for k in range(120):
        has = k % 3 != 0
        n = 4
        lab = np.zeros(n, int)
        if has:
            lab[rng.integers(n)] = 1
        for i in range(n):
            r = dict(set="toy", frame=f"toy/{k}", has_needle=int(has), label=int(lab[i]), eligible=1)
            for f in FEATURE_NAMES:
                r[f] = float(rng.uniform(0, 1))
            # the needle is the straighter one; nothing else tells
            r["straightness"] = float(rng.uniform(0.85, 1.0) if lab[i] else rng.uniform(0.3, 0.8))
            rows.append(r)
    model, report = fs.fit(rows)
    assert report["converged"]
    toy = report["per_set"]["toy"]
    assert toy["found_right"] >= 0.9 * toy["needle"] and toy["false_found"] <= 0.1 * toy["no_needle"]
    assert np.all(np.diff(_curve(model, "straightness")) >= -1e-9)
    # the ramps the fit works on and the hinges the model stores give the same curve
    T = fs._ramp_matrix(((0.2, 0.5),))
    x = np.linspace(-1, 2, 13)[:, None]
    H = hinge_basis(x, ((0.2, 0.5),))
    np.testing.assert_allclose(H @ T, np.stack([np.minimum(x[:, 0], 0.2), np.clip(x[:, 0], 0.2, 0.5) - 0.2,
                                                np.maximum(x[:, 0], 0.5) - 0.5], axis=1), atol=1e-12)


def test_cross_validation_holds_each_set_out_of_its_own_fit():
    # two sets whose needles are told apart by different features: fitted on both, each set is
    # mostly separated; held out, the model fitted on the other set has learnt the wrong feature
    # and finds few
    fs = _fit_script()
    rng = np.random.default_rng(1)
    rows = []
    for st, tell in (("a", "straightness"), ("b", "brightness")):
        for k in range(90):
            has = k % 3 != 0
            lab = np.zeros(4, int)
            if has:
                lab[rng.integers(4)] = 1
            for i in range(4):
                r = dict(set=st, frame=f"{st}/{k}", has_needle=int(has), label=int(lab[i]), eligible=1)
                for f in FEATURE_NAMES:
                    r[f] = float(rng.uniform(0, 1))
                r[tell] = float(rng.uniform(0.85, 1.0) if lab[i] else rng.uniform(0.3, 0.8))
                rows.append(r)
    full = fs.separation(fs.fit(rows)[0], rows)
    held = fs.cross_validate(rows)
    assert sorted(held) == ["a", "b"]
    for st in ("a", "b"):
        assert held[st]["needle"] == full[st]["needle"] == 60
        # (measured: 37 and 34 fitted on both, 8 and 6 held out)
        assert full[st]["found_right"] >= 30
        assert held[st]["found_right"] <= 15
    table = fs.cv_table(rows).splitlines()
    assert len(table) == 4 and table[2].startswith(f"| a | 60 | {full['a']['found_right']} / {held['a']['found_right']} |")


def test_the_shipped_table_is_what_the_localizer_gives_today():
    # the table the score is fitted on must be the current candidate search's and evidence's:
    # recompute every data/samples frame and the first synthetic scenes and compare row for row.
    # On this machine every frame agrees to the table's 6 digits (the search is bit for bit
    # reproducible); another CPU's vector code may move a 1-deg bin in a frame or two, so up to
    # 3 of the 41 may differ. A table left behind by a change of the search differs in most
    # (the one before the search became reproducible: 20 of the 33 samples).
    fs = _fit_script()
    table = {}
    for r in fs.read_table():
        table.setdefault(r["frame"], []).append(r)
    from needleloc.evaluate import load_truth
    ts = load_truth(fs.HERE / "samples" / "truth.json")
    todo = [("samples", t.image, fs.read_image(t.path), t.pixel_mm if t.pixel_mm is not None else ts.pixel_mm,
             t.entry if t.needle else None, t.tip) for t in ts]
    rng = np.random.default_rng(fs.SYNTH_SEED)
    for i in range(8):
        im, has = fs.synthetic_scene(rng)
        todo.append(("synth", f"synth_{i:03d}", im.image, 0.06, im.truth.entry if has else None, im.truth.tip))
    assert len(todo) == 41

    def same(a, b):
        if (a["label"], a["eligible"]) != (b["label"], b["eligible"]):
            return False
        return all((math.isnan(a[f]) and math.isnan(b[f])) or abs(a[f] - b[f]) <= 2e-5 * max(1.0, abs(b[f]))
                   for f in FEATURE_NAMES + fs.GEOMETRY)

    differ = []
    for args in todo:
        new = fs.frame_rows(*args)
        old = table[new[0]["frame"]]
        if len(new) != len(old) or not all(same(a, b) for a, b in zip(new, old)):
            differ.append(new[0]["frame"])
    assert len(differ) <= 3, f"refit the score (data/fit_score.py): the table differs in {differ}"
