"""coursework (beside the notebooks): the exercise Check, check_number, signature and the widget Explorer."""

import math

import matplotlib

matplotlib.use("Agg")

import ipywidgets as w
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest

from coursework import Check, Explorer, check_number, display_bundle, not_answered, signature


def test_check_prints_and_is_truthy():
    c = Check(True, "fine")
    assert bool(c) and str(c) == "Correct: fine" and "**Correct.**" in c._repr_markdown_()
    n = Check(False, "off by 2")
    assert not n and str(n) == "Not yet: off by 2"


def test_not_answered():
    assert not_answered(None) and not_answered(...) and not not_answered(0) and not not_answered("")


def test_check_number_tolerances_and_messages():
    ok = check_number(3.0103, 3.0103, what="attenuation", unit="dB/cm")
    assert ok.ok and "3.0103 dB/cm" in ok.message
    assert check_number(101.0, 100.0).ok                       # default: 1 %
    assert not check_number(102.0, 100.0).ok
    assert check_number(100.4, 100.0, abs_tol=0.5).ok and not check_number(100.6, 100.0, abs_tol=0.5).ok
    bad = check_number(1.50515, 3.0103, what="attenuation", unit="dB/cm", hint="10/d is the power form.")
    assert not bad.ok and "factor 0.5" in bad.message and "power form" in bad.message
    assert "no answer yet" in check_number(None, 1.0, what="x").message
    assert "should be a number" in check_number("abc", 1.0).message
    assert "finite" in check_number(math.nan, 1.0).message
    assert check_number(np.float32(2.0), 2.0).ok               # numpy scalars are numbers


def test_signature_sees_changes():
    a = np.zeros((4, 4))
    b = a.copy()
    b[1, 1] = 1
    assert signature(a) == signature(a.copy()) != signature(b)
    assert signature(pd.DataFrame({"x": [1]})) != signature(pd.DataFrame({"x": [2]}))
    assert signature("abc") != signature("abd")
    f1, ax1 = plt.subplots()
    ax1.plot([0, 1], [0, 1])
    f2, ax2 = plt.subplots()
    ax2.plot([0, 1], [1, 0])
    assert signature(f1) != signature(f2)
    plt.close("all")


def test_explorer_renders_on_every_change():
    seen = []

    def render(n, label):
        seen.append((n, label))
        fig, ax = plt.subplots(figsize=(2, 2))
        ax.plot(np.arange(n) ** 2)
        ax.set_title(label)
        return fig

    ex = Explorer(render=render, controls={"n": w.IntSlider(value=3, min=2, max=10),
                                           "label": w.Dropdown(options=["a", "b"], value="a")})
    assert ex.calls == 1 and seen == [(3, "a")] and ex.values() == {"n": 3, "label": "a"}
    s0 = ex.last_signature
    ex.controls["n"].value = 7                              # as a user moving the slider
    assert ex.calls == 2 and seen[-1] == (7, "a") and ex.last_signature != s0
    ex.set(label="b")
    assert seen[-1] == (7, "b") and ex.calls == 3
    assert isinstance(ex.widget, w.VBox) and ex.widget.children[-1] is ex.output
    with pytest.raises(KeyError, match="no control"):
        ex.set(nope=1)
    plt.close("all")


def test_explorer_with_text_render():
    ex = Explorer(render=lambda k: f"k = {k}", controls={"k": w.FloatSlider(value=1.0)})
    assert ex.last == "k = 1.0"
    ex.controls["k"].value = 2.5
    assert ex.last == "k = 2.5"
    assert ex.output.outputs[0]["data"] == {"text/plain": "k = 2.5"}


def test_explorer_output_holds_the_rendered_png():
    import base64

    from matplotlib.figure import Figure

    def render(n):
        fig = Figure(figsize=(2, 2))               # bare Figure, no pyplot
        fig.add_subplot().plot(range(n))
        return fig

    ex = Explorer(render=render, controls={"n": w.IntSlider(value=2, min=2, max=9)})
    (out,) = ex.output.outputs
    png = base64.b64decode(out["data"]["image/png"])
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and out["output_type"] == "display_data"
    s0 = ex.last_signature
    ex.controls["n"].value = 9
    assert ex.last_signature != s0 and ex.output.outputs[0]["data"]["image/png"] != out["data"]["image/png"]
    df = pd.DataFrame({"a": [1, 2]})
    assert "<table" in display_bundle(df)["data"]["text/html"]
    assert display_bundle(Check(True, "yes"))["data"]["text/markdown"].startswith("**Correct.**")


def test_as_number_near_first_mistake():
    from coursework import as_number, first_mistake, near

    assert as_number("2.5") == 2.5 and as_number(np.int64(3)) == 3.0
    assert as_number("x") is None and as_number(None) is None and as_number(math.inf) is None
    assert near(100.9, 100.0) and not near(101.1, 100.0) and near(101.5, 100.0, 0.02)
    assert not near(0.0, 0.0) and not near(math.nan, 1.0)
    mistakes = [(50.0, "half: you used 10/d"), (200.0, "double")]
    assert first_mistake(50.2, mistakes) == "half: you used 10/d"
    assert first_mistake(199.0, mistakes) == "double" and first_mistake(120.0, mistakes) is None


def test_check_choice():
    from coursework import check_choice

    why = {"a": "a is about speed", "c": "c is about memory"}
    assert check_choice("b", "b", why, "b: the GIL").message == "b: the GIL"
    assert check_choice(" (B) ", "b", why, "ok").ok
    r = check_choice("a", "b", why, "ok")
    assert not r.ok and r.message == "(a) is not it: a is about speed"
    r = check_choice("z", "b", why, "ok")
    assert not r.ok and "'a', 'b', 'c'" in r.message and "'z'" in r.message
    r = check_choice(None, "b", why, "ok", name="answer_2")
    assert not r.ok and r.message.startswith("no answer yet: set answer_2")
    assert check_choice(3, "b", why, "ok").ok is False                 # not a letter: no exception
