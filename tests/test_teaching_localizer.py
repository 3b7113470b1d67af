"""Teaching helpers of notebooks 3 (Gabor filter) and 4 (localization step by step).

Render callbacks and figures are called without a kernel; explorers are driven
by setting control values; checkers are fed right, typical wrong and missing
answers. Reference values are hand calculations, not the code under test.
"""

import math

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest

from needleloc import threshold
from needleloc.settings import DEFAULT_SETTINGS
from coursework import gabor as tg
from coursework import localization as tl


# --------------------------------------------------------------------------- notebook 3

def test_samples_and_truth():
    names = tg.sample_names()
    assert len(names) == 33 and len(tg.needle_samples()) == 28
    img, t = tg.load_sample("agar_L35_01.png")
    assert img.shape == (480, 640) and img.dtype == np.uint8
    assert t.angle_deg == 35.0
    with pytest.raises(ValueError, match="agar_L35_01.png"):
        tg.load_sample("agar_L35_1.png")


def test_line_contrast_synthetic():
    # a bright horizontal line on noise: high contrast on the line, ~0 on a line elsewhere
    rng = np.random.default_rng(0)
    r = rng.normal(0, 1, (100, 200))
    r[50, :] += 10
    assert tg.line_contrast(r, (0, 50), (199, 50), 4.0) > 8
    assert abs(tg.line_contrast(r, (0, 20), (199, 20), 2.0)) < 1.5
    with pytest.raises(ValueError):
        tg.line_contrast(r, (0, 0), (0, 0), 4.0)


def test_relation_table_hand_values():
    df = tg.relation_table((14.0,))
    assert df.lambda_octave_px[0] == pytest.approx(25.0)      # 14 / 0.56
    assert df.lambda_thesis_px[0] == pytest.approx(7.84)      # 0.56 * 14


def test_kernel_figure():
    fig = tg.kernel_figure(theta_deg=90.0)
    assert len(fig.axes) == 3
    assert "Re{g}" in fig.axes[0].get_title() and "Im{g}" in fig.axes[1].get_title()
    # 22G defaults: sigma 13.1, lambda 23.3 px, 81 px kernel
    assert "81 x 81" in fig._suptitle.get_text()
    assert fig.axes[0].images[0].get_array().shape == (81, 81)


def test_orientation_tuning_peaks_at_angle_plus_90():
    df = tg.orientation_tuning("agar_L35_01.png", np.arange(95.0, 180.0, 10.0))
    best = df.theta_deg[df.contrast.idxmax()]
    assert best == 125.0                                      # 35 + 90
    assert df.contrast.max() > 3 * df.contrast.min()


def test_contrast_table_octave_wins_on_water():
    df = tg.contrast_table(["water_L45_01.png"])
    assert df.contrast_octave[0] > df.contrast_thesis[0] > 0


def test_figures_reproduce_source():
    fig = tg.filter_bank_figure()
    assert "Fig. 10" in fig._suptitle.get_text()
    assert sum(ax.get_visible() for ax in fig.axes) == 7
    fig = tg.comparison_figure()
    assert "Fig. 8" in fig._suptitle.get_text() and len(fig.axes) == 6
    assert [ax.get_title()[:3] for ax in fig.axes] == ["(a)", "(b)", "(c)", "(d)", "(e)", "(f)"]
    assert len(tg.relation_figure().axes) == 4
    assert len(tg.tuning_figure(("agar_L35_01.png",)).axes[0].lines) == 2


def test_render_gabor():
    fig = tg.render_gabor(sigma=13.1, lambd=23.3, theta_deg=125.0, relation="free", image="agar_L35_01.png")
    assert len(fig.axes) == 3
    assert "best theta = 125" in fig.axes[2].get_title()
    fig = tg.render_gabor(sigma=10.0, relation="thesis", image="noneedle_agar_01.png")
    assert "lambda = 5.6 px" in fig._suptitle.get_text()       # 0.56 * 10
    assert "no needle" in fig.axes[2].get_title()
    with pytest.raises(ValueError):
        tg.render_gabor(relation="bogus")
    with pytest.raises(ValueError):
        tg.render_gabor(sigma=0.0)


def test_gabor_explorer_reacts():
    ex = tg.make_gabor_explorer()
    assert ex.calls == 1
    for name, value in (("theta_deg", 35.0), ("sigma", 8.0), ("relation", "thesis"),
                        ("image", "water_L45_01.png")):
        sig, calls = ex.last_signature, ex.calls
        ex.controls[name].value = value
        assert ex.calls == calls + 1 and ex.last_signature != sig, name


def _kernel_by_hand(theta_deg, sigma, lambd, radius):
    # eqs. (8)-(11) written out here, independent of needleloc.gabor
    ks = 2 * radius + 1
    k = np.empty((ks, ks))
    th = math.radians(theta_deg)
    for r in range(ks):
        for c in range(ks):
            x, y = c - radius, r - radius
            xp = x * math.cos(th) + y * math.sin(th)
            yp = -x * math.sin(th) + y * math.cos(th)
            k[r, c] = math.exp(-(xp * xp + yp * yp) / (2 * sigma * sigma)) * math.sin(2 * math.pi * xp / lambd)
    return k


def test_check_3_1_accepts_a_kernel_written_from_the_equations():
    r = tg.check_3_1(_kernel_by_hand)
    assert r.ok and "4 parameter sets" in r.message


@pytest.mark.parametrize("slip, words", [
    (lambda t, s, l, r: _kernel_by_hand(t, s, l, r).T, "transposed"),
    (lambda t, s, l, r: -_kernel_by_hand(t, s, l, r), "sign is flipped"),
    (lambda t, s, l, r: _kernel_by_hand(-t, s, l, r), "-theta"),
    (lambda t, s, l, r: _kernel_by_hand(t, l, s, r), "swapped"),
    (lambda t, s, l, r: _kernel_by_hand(t, s, 2 * math.pi * l, r), "2 pi is missing"),
    (lambda t, s, l, r: _kernel_by_hand(t, s, l, r)[1:], "shape"),
    (lambda t, s, l, r: 1.1 * _kernel_by_hand(t, s, l, r), "differs from Im{g}"),
    (lambda t, s, l, r: 1 / 0, "ZeroDivisionError"),
])
def test_check_3_1_names_the_slip(slip, words):
    r = tg.check_3_1(slip)
    assert not r.ok and words in r.message, r.message


def test_check_3_1_real_part_and_degrees():
    def real(t, s, l, r):
        y, x = np.mgrid[-r:r + 1, -r:r + 1].astype(float)
        xp = x * np.cos(np.radians(t)) + y * np.sin(np.radians(t))
        return np.exp(-(x * x + y * y) / (2 * s * s)) * np.cos(2 * np.pi * xp / l)

    assert "real (even) part" in tg.check_3_1(real).message
    assert "radians" in tg.check_3_1(lambda t, s, l, r: _kernel_by_hand(math.degrees(t), s, l, r)).message
    assert "no answer" in tg.check_3_1(None).message
    assert "your function" in tg.check_3_1(3.0).message


def test_check_3_2():
    assert tg.check_3_2(230).ok
    r = tg.check_3_2(50)
    assert not r.ok and "sign" in r.message
    r = tg.check_3_2(140)
    assert not r.ok and "Add 90" in r.message
    r = tg.check_3_2(220)                                     # 225 + 40 - 45, printed eq. 13
    assert not r.ok and "eq. 13 as printed" in r.message
    r = tg.check_3_2(math.radians(230))
    assert not r.ok and "radians" in r.message
    assert not tg.check_3_2(None).ok and not tg.check_3_2("abc").ok


@pytest.mark.parametrize("theta", [-130, 590])
def test_check_3_2_same_orientation_outside_the_range(theta):
    # -130 = 230 - 360: the glitch said "lines at 140 deg, not at the needle's 140 deg"
    r = tg.check_3_2(theta)
    assert not r.ok and "same orientation as 230" in r.message and "[90, 270)" in r.message
    assert "not at the needle's" not in r.message


def test_check_3_2_other_wrong_angle_says_where_its_lines_run():
    r = tg.check_3_2(200)       # lines at 110 deg
    assert not r.ok and "lines at 110 deg" in r.message and "needle lies at 140 deg" in r.message


def test_check_3_3_with_the_measured_values(monkeypatch):
    # the reference is a measurement with needleloc.evaluate (the solution notebook runs it);
    # here the checker's logic on given values
    monkeypatch.setattr(tg, "_tip_rms_mm", {"octave": 0.45, "thesis": 1.37}.get)
    assert tg.check_3_3((0.45, 1.37)).ok and tg.check_3_3((0.452, 1.36)).ok
    assert "swapped" in tg.check_3_3((1.37, 0.45)).message
    assert "pixels" in tg.check_3_3((0.45 / 0.06, 1.37 / 0.06)).message
    assert not tg.check_3_3((0.3, 1.37)).ok
    assert "no answer" in tg.check_3_3(None).message and not tg.check_3_3("x").ok


# --------------------------------------------------------------------------- notebook 4

def test_localize_cached_and_validated():
    r = tl.localize("agar_L35_01.png")
    assert r is tl.localize("agar_L35_01.png")
    assert r.found and abs(r.angle_deg - 35.0) < 1.0
    S = r.intermediates
    assert S.frame.shape == (480, 640) and S.hypotheses.candidates and S.tip is not None
    # the threshold kind goes into the settings, everything else stays the default
    s = tl.settings_for("otsu")
    assert s.threshold.kind == "otsu" and s.gabor == DEFAULT_SETTINGS.gabor
    assert s.threshold.tip_kind == DEFAULT_SETTINGS.threshold.tip_kind
    # entry is the localizer's entry-side hint: candidates' angles limited to (0, 90) deg
    h = tl.localize("agar_L35_01.png", "tuned", "left").intermediates.hypotheses
    assert h.angle_range_deg is not None and all(0 < c.angle_deg < 90 for c in h.candidates)
    with pytest.raises(ValueError):
        tl.localize("agar_L35_01.png", "bogus")


def test_eq13_table_printed_form_wrong_for_right_entry():
    df = tl.eq13_table(["agar_L35_01.png", "water_R160_01.png"])
    left, right = df.iloc[0], df.iloc[1]
    assert left.theta_printed == left.theta_corrected
    # right entry: printed gives 270 - angle, i.e. an error of |2 angle - 270| ~ 50 deg at 160 deg
    assert right.theta_corrected - right.theta_printed == pytest.approx(2 * right.angle_corrected - 270,
                                                                       abs=0.05)
    assert right.error_printed > 45
    assert right.error_corrected < 1.0


def test_whole_frame_is_the_axis_stage_over_the_frame():
    r = tl.localize("agar_L35_01.png")
    gab = r.intermediates.gabor
    wf = tl.whole_frame("agar_L35_01.png")
    assert wf.theta_deg == gab.theta_deg and wf.u8.shape == wf.median.shape == (480, 640)
    # the band's medians are the localizer's histogram
    assert threshold.thresholds(wf.band_medians) == gab.thresholds
    # the whole-frame response, on the axis stage's grey scale, sampled where the strip is
    st, kr = gab.strip, int(math.ceil(3 * gab.sigma))
    R, C = np.meshgrid(np.arange(kr, st.image.shape[0] - kr), np.arange(st.pad, st.image.shape[1] - st.pad),
                       indexing="ij")
    P = st.to_image(R, C)
    ok = (P[..., 0] >= 0) & (P[..., 0] <= 639) & (P[..., 1] >= 0) & (P[..., 1] <= 479)
    xi, yi = np.round(P[..., 0][ok]).astype(int), np.round(P[..., 1][ok]).astype(int)
    a, b = wf.u8[yi, xi].astype(float), gab.u8[R[ok], C[ok]].astype(float)
    assert np.corrcoef(a, b)[0, 1] > 0.98 and abs(a.mean() - b.mean()) < 0.1 * b.mean()
    # the band's binary image drawn onto the frame: the RANSAC points are white there
    ax = r.intermediates.axis
    img = tl.strip_to_image(st, ax.binary, (480, 640))
    px = np.round(ax.points).astype(int)
    assert (img[px[:, 1], px[:, 0]] > 0).mean() > 0.95


def test_tip_geometry_maps_tip_column():
    r = tl.localize("agar_L35_01.png")
    tip = r.intermediates.tip
    X, Y = tl.tip_geometry(r)
    assert X.shape == Y.shape == tip.tip_map.prob.shape
    # the localizer's tip and entry are tip-map columns on the centre row, moved across by
    # tip_shift_px and centre_shift_px: tip_point gives them back, and the grid's columns run
    # along entry -> tip
    assert np.allclose(tl.tip_point(r, tip.columns[4], tip.tip_shift_px), r.tip, atol=1e-6)
    assert np.allclose(tl.tip_point(r, tip.first_column), r.entry, atol=1e-6)
    half = (X.shape[0] - 1) // 2
    u = (tl.tip_point(r, 50.0) - tl.tip_point(r, 0.0)) / 50
    assert np.allclose(u, (r.tip - r.entry) / np.hypot(*(r.tip - r.entry)), atol=0.01)
    d = np.array([X[half, 50] - X[half, 0], Y[half, 50] - Y[half, 0]]) / 50
    assert np.allclose(d, u, atol=1e-6)
    # the tip map's grid is the strip the binary ROI was taken from
    assert np.array_equal(tl.tip_binary_at(r), tip.binary)
    assert (tl.tip_binary_at(r, "otsu") > 0).sum() >= (tip.binary > 0).sum()   # T_otsu <= T_mean


def test_tip_error_table_refinement_helps():
    df = tl.tip_error_table(["agar_L35_01.png", "gelatin_L25_01.png"])
    assert list(df.image) == ["agar_L35_01.png", "gelatin_L25_01.png"] and df.found.all()
    # targets: the final tip within 1 mm, and closer than the eq. (33) argmax alone (the refinement
    # to the end of the white run and the half-level crossing helps)
    assert (df.final_mm < 1.0).all()
    assert (df.final_mm < df.eq33_mm).all()


def test_entropy_table_consistent_with_eqs():
    df = tl.entropy_table(("agar_L35_01.png", "gelatin_L40_01.png"))
    assert len(df) == 2 and set(df.used) <= {"tuned", "otsu", "mean"}
    for _, a in df.iterrows():
        assert a.alpha == pytest.approx(a.H + a.Hb / a.Hf - a.W_ratio, abs=2e-3)    # eq. 25
        assert a.clipped == (a.alpha * a.T_otsu > 255)
        if a.clipped:                                                            # eq. 26, clipped
            assert a.T_tuned == 255.0 and a.white_tuned == 0.0
        else:
            assert a.T_tuned == pytest.approx(a.alpha * a.T_otsu, abs=0.2)
        assert a.T_mean == pytest.approx((a.T_otsu + a.T_tuned) / 2, abs=0.1)
        assert a.white_otsu >= a.white_tuned
    # the table's thresholds are the localizer's
    th = tl.localize("gelatin_L40_01.png").intermediates.gabor.thresholds
    assert df.T_otsu[1] == th.otsu and df.alpha[1] == round(th.alpha, 3)


@pytest.mark.parametrize("fn, fig_no, n_min", [
    (tl.quadrant_figure, "Fig. 12", 10), (tl.binarization_figure, "Fig. 14", 8),
    (tl.entropy_figure, "Fig. 16", 16), (tl.roi_figure, "Fig. 15", 2),
    (tl.tip_steps_figure, "Fig. 19", 8),
])
def test_reproduced_figures(fn, fig_no, n_min):
    fig = fn()
    assert fig_no in fig._suptitle.get_text()
    assert len(fig.axes) >= n_min


def test_roi_figure_corners_hand_values():
    fig = tl.roi_figure(thickness_px=60.0)
    # segment (40, 30)-(260, 170): w = 220, h = 140, l = 260.77; xs = 60*140/(2l) = 16.1, ys = 25.3
    texts = " ".join(t.get_text() for t in fig.axes[0].texts)
    assert "(f) (24, 55)" in texts and "(th) (276, 145)" in texts


def test_tip_map_3d():
    fig = tl.tip_map_3d_figure(("agar_L50_01.png",), title="Fig. 20")
    ax = fig.axes[0]
    assert ax.name == "3d" and ax.get_zlim()[1] > 1.0
    r = tl.localize("agar_L50_01.png")
    Z = tl.tip_map_image(r, 4)
    assert Z.shape == (120, 160) and Z.max() == pytest.approx(r.intermediates.tip.tip_map.prob.max())


def test_candidates_figure_and_table():
    name = "water_L45_01.png"
    hyp = tl.localize(name).intermediates.hypotheses
    n = len(hyp.candidates)
    df = tl.candidates_table(name)
    assert list(df["rank"]) == list(range(1, n + 1))
    assert list(df.probability) == sorted(df.probability, reverse=True)
    assert df.probability.iloc[0] == round(hyp.best_probability, 3)
    fig = tl.candidates_figure(name)
    img_ax, bar_ax = fig.axes
    assert len(img_ax.lines) >= n                         # one segment per candidate (+ truth)
    heights = [p.get_height() for p in bar_ax.patches]
    assert len(heights) == n + 1                          # the candidates and "none"
    assert heights[:-1] == pytest.approx(sorted(hyp.probabilities, reverse=True))
    assert heights[-1] == pytest.approx(max(0.0, 1.0 - float(np.sum(hyp.probabilities))))


def test_evaluation_and_overlays():
    rep = tl.evaluation()
    # target: every no-needle image rejected, at least 90 % of the needles found (now 26-27/28)
    assert rep.n_images == 33 and rep.rejection_rate == 1.0 and rep.detection_rate >= 0.9
    fig = tl.overlay_grid()
    assert sum(ax.get_visible() for ax in fig.axes) == 33


def test_failure_figure():
    fig = tl.failure_figure()
    titles = [ax.get_title() for ax in fig.axes]
    # the quadrant method (alpha = 135) misses the 8 deg needle; the localizer finds it
    quad_error = float(titles[1].split("error")[1].split("deg")[0])
    assert quad_error > 20
    assert "found" in titles[2] and "not found" not in titles[2]


def test_render_stage_every_stage(monkeypatch):
    for st in tl.STAGES:
        fig = tl.render_stage("agar_L35_01.png", st, "tuned")
        assert len(fig.axes) == 1 and st in fig.axes[0].get_title()
    fig = tl.render_stage("agar_L35_01.png", tl.STAGES[5], "otsu")
    assert "otsu T = " in fig.axes[0].get_title()
    fig = tl.render_stage("noneedle_water_01.png", tl.STAGES[9], "tuned")
    assert "no needle here" in fig.axes[0].get_title()
    with pytest.raises(ValueError):
        tl.render_stage(stage="bogus")
    # a frame that ended early (a constant frame: no candidate) shows which stages it reached
    from needleloc.locate import locate
    blank = locate(np.full((480, 640), 90, np.uint8), return_intermediates=True)
    assert not blank.found and blank.intermediates.hypotheses is None
    monkeypatch.setattr(tl, "localize", lambda *a, **k: blank)
    title = tl.render_stage("agar_L35_01.png", tl.STAGES[3]).axes[0].get_title()
    assert "not reached" in title and blank.reason in title
    assert "not reached" not in tl.render_stage("agar_L35_01.png", tl.STAGES[1]).axes[0].get_title()


def test_stage_explorer_reacts():
    ex = tl.make_stage_explorer()
    for name, value in (("stage", tl.STAGES[3]), ("threshold_kind", "otsu"),
                        ("image", "water_R140_01.png"), ("stage", tl.STAGES[9])):
        sig, calls = ex.last_signature, ex.calls
        ex.controls[name].value = value
        assert ex.calls == calls + 1 and ex.last_signature != sig, name


def _tuned_by_hand(img):
    # eqs. (21)-(26) written out here from the printed forms, with OpenCV's Otsu only
    t = threshold.otsu_threshold(img)
    n = img.size
    p = np.bincount(img.ravel(), minlength=256) / n
    H = -sum(v * math.log2(v) for v in p if v > 0)
    T = int(t)
    pb, pf = p[:T + 1].sum(), p[T + 1:].sum()
    Hb = -sum(v / pb * math.log(v / pb) for v in p[:T + 1] if v > 0)
    Hf = -sum(v / pf * math.log(v / pf) for v in p[T + 1:] if v > 0)
    w = np.count_nonzero(img >= t) / n
    return min((H + Hb / Hf - w) * t, 255.0)


def test_ex1_images_cover_clipped_and_unclipped_thresholds():
    imgs = tl.ex1_images()
    assert len(imgs) == 6 and all(a.dtype == np.uint8 and a.ndim == 2 for a in imgs)
    tuned = [_tuned_by_hand(a) for a in imgs]
    assert sum(t == 255.0 for t in tuned) >= 2 and sum(t < 250.0 for t in tuned) >= 1


def test_check_4_1_accepts_the_equations_written_out():
    r = tl.check_4_1(_tuned_by_hand)
    assert r.ok and "6 images" in r.message


@pytest.mark.parametrize("slip, words", [
    (lambda im: threshold.otsu_threshold(im), "T_otsu itself"),
    (lambda im: 255.0, "the library's tuned threshold is"),
    (lambda im: "x", "ValueError"),
])
def test_check_4_1_names_the_slip(slip, words):
    r = tl.check_4_1(slip)
    assert not r.ok and words in r.message, r.message


def test_check_4_1_unclipped_and_inverted_ratio():
    def no_clip(im):
        t = threshold.otsu_threshold(im)
        H, Hb, Hf = threshold.entropies(im, t)
        return (H + Hb / Hf - threshold.w_ratio(im, t)) * t

    def inverted(im):
        t = threshold.otsu_threshold(im)
        H, Hb, Hf = threshold.entropies(im, t)
        return min((H + Hf / Hb - threshold.w_ratio(im, t)) * t, 255.0)

    assert "clip it at 255" in tl.check_4_1(no_clip).message
    assert "Hb / Hf" in tl.check_4_1(inverted).message
    assert "no answer" in tl.check_4_1(None).message and "your function" in tl.check_4_1(4).message


def test_check_4_2():
    ref = 180 - math.degrees(math.atan(252 / 300))           # 139.97
    assert tl.check_4_2(ref).ok
    r = tl.check_4_2(math.degrees(math.atan(252 / 300)))     # 40.03: y up
    assert not r.ok and "flipped y" in r.message
    r = tl.check_4_2(-math.degrees(math.atan(252 / 300)))    # -40.03: tip -> entry, not reduced
    assert not r.ok and "modulo 180" in r.message
    r = tl.check_4_2(math.radians(ref))
    assert not r.ok and "radians" in r.message
    assert not tl.check_4_2(100.0).ok
    assert not tl.check_4_2(None).ok and not tl.check_4_2("x").ok


def test_check_4_2_angle_not_reduced_modulo_180():
    # the glitch: 220.03 was answered with "a factor 1.57"
    r = tl.check_4_2(220.03)
    assert not r.ok and "factor" not in r.message
    assert "[0, 180)" in r.message and "flipped y" in r.message
    r = tl.check_4_2(319.97)                                 # the right line, + 180
    assert not r.ok and "modulo 180" in r.message and "139.97" in r.message
    r = tl.check_4_2(100.0)
    assert not r.ok and "factor" not in r.message and "40.0 deg off" in r.message


def test_check_4_3_with_the_measured_values(monkeypatch):
    monkeypatch.setattr(tl, "_angle_rms_deg", {"tuned": 0.33, "otsu": 0.84}.get)
    assert tl.check_4_3((0.33, 0.84)).ok and tl.check_4_3((0.335, 0.83)).ok
    assert "tuned threshold gives the better" in tl.check_4_3((0.33, 0.84)).message
    assert "swapped" in tl.check_4_3((0.84, 0.33)).message
    assert "radians" in tl.check_4_3((math.radians(0.33), math.radians(0.84))).message
    assert not tl.check_4_3((0.5, 0.84)).ok
    assert "no answer" in tl.check_4_3(None).message and not tl.check_4_3(3).ok
