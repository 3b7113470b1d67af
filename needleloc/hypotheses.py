"""Second stage of the localizer: axis candidates, their evidence and their scores.

:func:`find_hypotheses` runs the ridge bank and the candidate search
(:mod:`needleloc.candidates`) with the user's hints, measures every
candidate's evidence (:mod:`needleloc.evidence`) and scores them with the
fitted model (:mod:`needleloc.score`). Some candidates are no needle
whatever else they look like (:func:`candidate_eligible`): one that is not
brighter than both of its sides (``contrast_min <= 0``: an edge between a
bright and a dark part, not a ridge), one shorter than the shortest accepted
shaft (``ScoreSettings.min_length_mm``), one steeper than any in-plane
insertion (``ScoreSettings.max_steepness_deg``: a screen's ruler, a
reverberation column, a shadow's edge) and one that lies along the probe's
face and reaches the region's boundary at both ends (it crosses the whole
image: a tissue layer or a membrane; a needle's tip lies inside). They get probability 0 and take no part in the
others' probabilities -- the model is fitted on the eligible candidates
only (``data/fit_score.py``). The best candidate and its
probability decide which line the full-resolution axis stage
(:mod:`needleloc.axis`) refines, and whether the frame holds a needle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from needleloc.candidates import LineCandidate, RidgeMaps, line_candidates, ridge_bank
from needleloc.evidence import CandidateEvidence, candidate_evidence, region_stats
from needleloc.preprocess import Frame
from needleloc.region import distance_to_region_edge
from needleloc.score import ScoreModel, load_model
from needleloc.settings import DEFAULT_SETTINGS, Hints, LocalizerSettings

__all__ = ["Hypotheses", "find_hypotheses", "bank_factor", "candidate_eligible", "crosses_as_layer",
           "same_line", "line_tolerance_px", "LINE_ANGLE_TOL_DEG"]

#: Two candidates lie on one line when their angles differ by at most this (deg) and both ends
#: of one are within :func:`line_tolerance_px` of the other's line -- the rule by which
#: ``data/fit_score.py`` labels a candidate as the needle (within 6 deg of the true axis, within
#: max(12 px, 2 % of the diagonal) of it).
LINE_ANGLE_TOL_DEG = 6.0


def line_tolerance_px(shape) -> float:
    """Distance (px) within which a candidate lies on a line: max(12 px, 2 % of the frame's diagonal)."""
    h, w = shape[:2]
    return max(12.0, 0.02 * float(np.hypot(h, w)))


def same_line(a: LineCandidate, b: LineCandidate, tol_px: float, angle_tol_deg: float = LINE_ANGLE_TOL_DEG) -> bool:
    """Whether segment ``b`` lies on the line of segment ``a`` (angles and both ends of ``b``).

    Parameters
    ----------
    a, b : LineCandidate
    tol_px : float
        Largest distance of either end of ``b`` from ``a``'s (infinite) line (px).
    angle_tol_deg : float
        Largest difference of the two angles, modulo 180 (deg).
    """
    d = abs(float(a.angle_deg) - float(b.angle_deg)) % 180.0
    if min(d, 180.0 - d) > angle_tol_deg:
        return False
    u = a.direction
    nrm = np.array([-u[1], u[0]])
    return all(abs(float((np.asarray(q, float) - a.start) @ nrm)) <= tol_px for q in (b.start, b.end))


@dataclass(frozen=True, eq=False)
class Hypotheses:
    """The candidates of a frame, strongest segment first.

    Attributes
    ----------
    bank : tuple of RidgeMaps
        The ridge filter at each scale.
    candidates : tuple of LineCandidate
    evidence : tuple of CandidateEvidence or None
        None for a candidate found ineligible before it was measured (too short,
        or crossing the region).
    probabilities : ndarray
        Each candidate's probability of being the needle (the rest, ``1 -
        sum``, is "no needle"); 0 for the ineligible ones.
    angle_range_deg : (float, float) or None
        The angle constraint of the hints that were applied.
    eligible : tuple of str
        Per candidate: ``""`` when it is scored, else why not
        (:func:`candidate_eligible`).
    line_tol_px : float
        :func:`line_tolerance_px` of the frame: how close to the best
        candidate's line another one must lie to count as the same line
        (:attr:`line_probability`).
    """

    bank: tuple
    candidates: tuple
    evidence: tuple
    probabilities: np.ndarray
    angle_range_deg: tuple | None = None
    eligible: tuple = ()
    line_tol_px: float = 12.0

    @property
    def best_index(self) -> int | None:
        if len(self.candidates) == 0:
            return None
        return int(np.argmax(self.probabilities))

    @property
    def best(self) -> LineCandidate | None:
        i = self.best_index
        return None if i is None else self.candidates[i]

    @property
    def best_probability(self) -> float:
        i = self.best_index
        return 0.0 if i is None else float(self.probabilities[i])

    @property
    def line_members(self) -> list[int]:
        """Indices of the scored candidates on the best candidate's line (:func:`same_line`), the best included."""
        i = self.best_index
        if i is None:
            return []
        b = self.candidates[i]
        return [j for j, c in enumerate(self.candidates)
                if j == i or (self.probabilities[j] > 0 and same_line(b, c, self.line_tol_px))]

    @property
    def line_probability(self) -> float:
        """Probability that the needle lies on the best candidate's line (what decides ``found``).

        The sum of the probabilities of the candidates on that line: the
        candidate search can return a shaft twice (at two scales, or in two
        pieces across a dim stretch), and the score's "which candidate is the
        needle" probabilities then split between them. The fit
        (``data/fit_score.py``) maximises the same sum: every candidate on the
        true axis counts as the needle.
        """
        return float(sum(float(self.probabilities[j]) for j in self.line_members))

    @property
    def line_end(self) -> np.ndarray | None:
        """The distal end (px) of the best candidate's line: the deepest end, along the best
        candidate's direction, of the candidates on it (a shaft found in two pieces across a dim
        stretch ends where the farther piece ends). None without candidates."""
        i = self.best_index
        if i is None:
            return None
        return self._line_end()[0]

    @property
    def line_end_sigma_px(self) -> float:
        """Scale (full-resolution px) of the ridge filter that found :attr:`line_end`: its
        ``sigma`` times its reduction (0.0 without candidates). The filter blurs the shaft's
        end over about this length, and the maximum-sum segment stops where the blurred
        ridge falls below ``segment_bias``: before the end."""
        i = self.best_index
        if i is None:
            return 0.0
        j = self._line_end()[1]
        rm = self.bank[self.candidates[j].scale] if self.candidates[j].scale < len(self.bank) else None
        return 0.0 if rm is None else float(rm.sigma * 0.5 * (rm.factor[0] + rm.factor[1]))

    def _line_end(self):
        """(deepest end of the line's candidates, index of the candidate it belongs to)."""
        b = self.candidates[self.best_index]
        u = b.direction
        ends = [(np.asarray(q, float), j) for j in self.line_members
                for q in (self.candidates[j].start, self.candidates[j].end)]
        return max(ends, key=lambda e: float((e[0] - b.start) @ u))

    def ranked(self) -> list[int]:
        """Candidate indices by decreasing probability."""
        return [int(i) for i in np.argsort(-self.probabilities, kind="stable")]


def bank_factor(frame: Frame, settings: LocalizerSettings = DEFAULT_SETTINGS) -> float:
    """Reduction of the bank's first scale: the expected shaft width spans 2.5 ``sigma_work``."""
    return max(frame.scale.shaft_px / (2.5 * settings.candidates.sigma_work), 1.0)


def crosses_as_layer(angle_deg: float, settings: LocalizerSettings = DEFAULT_SETTINGS) -> bool:
    """Whether a line at ``angle_deg`` that reaches the region's boundary at both ends is
    taken for a layer (within ``ScoreSettings.crossing_max_angle_deg`` of the horizontal)."""
    a = float(angle_deg) % 180.0
    return min(a, 180.0 - a) <= settings.score.crossing_max_angle_deg


def candidate_eligible(frame: Frame, cand: LineCandidate, evidence: CandidateEvidence | None, rm: RidgeMaps, *,
                       settings: LocalizerSettings = DEFAULT_SETTINGS) -> str:
    """Why ``cand`` cannot be the needle, or ``""`` when it can.

    Parameters
    ----------
    frame : Frame
    cand : LineCandidate
    evidence : CandidateEvidence or None
        Its evidence; None checks only what needs none (length and crossing).
    rm : RidgeMaps
        The scale that found it (its filter radius, ``3 sigma``, is how far inside the
        region a candidate can end at the most).
    settings : LocalizerSettings

    Returns
    -------
    str
        ``"too short"`` (shorter than ``ScoreSettings.min_length_mm``), ``"too steep"``
        (more than ``ScoreSettings.max_steepness_deg`` from the horizontal), ``"crosses the
        region"`` (within ``ScoreSettings.crossing_max_angle_deg`` of the horizontal and both
        ends within ``ScoreSettings.crossing_margin`` shaft widths plus a filter radius of
        the region's boundary, along the line), ``"no ridge"`` (``contrast_min <= 0``) or
        ``""``.
    """
    if cand.length_px < frame.scale.min_length:
        return "too short"
    a = float(cand.angle_deg) % 180.0
    if min(a, 180.0 - a) > settings.score.max_steepness_deg:
        return "too steep"
    reach = settings.score.crossing_margin * frame.scale.shaft_px + 3.0 * rm.sigma * max(rm.factor)
    u = cand.direction
    if (crosses_as_layer(cand.angle_deg, settings)
            and distance_to_region_edge(cand.end, u, frame.region.mask) < reach
            and distance_to_region_edge(cand.start, -u, frame.region.mask) < reach):
        return "crosses the region"
    if evidence is not None and not evidence.contrast_min > 0:
        return "no ridge"
    return ""


def find_hypotheses(frame: Frame, hints: Hints = Hints(), *,
                    settings: LocalizerSettings = DEFAULT_SETTINGS,
                    model: ScoreModel | None = None) -> Hypotheses:
    """Candidates, evidence and scores of a prepared frame.

    Parameters
    ----------
    frame : Frame
        From :func:`needleloc.preprocess.prepare`.
    hints : Hints
        Entry side, angle range, region of interest, previous axis.
    settings : LocalizerSettings
    model : ScoreModel or None
        None: ``settings.score.model_path`` or the shipped model.

    Returns
    -------
    Hypotheses
    """
    if model is None:
        model = load_model(settings.score.model_path)
    cs = settings.candidates
    bank = ridge_bank(frame.filled, frame.region.mask, bank_factor(frame, settings), cs)
    ar = hints.angle_range()
    roi = hints.roi_mask(frame.shape, frame.scale.shaft_px)
    cands = line_candidates(bank, angle_range_deg=ar, roi_mask=roi,
                            merge_offset_px=0.5 * frame.scale.shaft_px,
                            join_gap_px=cs.join_gap * frame.scale.shaft_px, settings=cs)
    # what needs no evidence is checked first: a too short or crossing candidate is not measured
    why = [candidate_eligible(frame, c, None, bank[c.scale], settings=settings) for c in cands]
    stats = {}
    ev = []
    for c, w in zip(cands, why):
        if w:
            ev.append(None)
            continue
        if c.scale not in stats:
            stats[c.scale] = region_stats(bank[c.scale], bank[c.scale].region)
        ev.append(candidate_evidence(c, bank[c.scale], stats[c.scale], shaft_px=frame.scale.shaft_px))
    ev = tuple(ev)
    why = tuple(w or candidate_eligible(frame, c, e, bank[c.scale], settings=settings)
                for c, e, w in zip(cands, ev, why))
    ok = [i for i, w in enumerate(why) if not w]
    p = np.zeros(len(cands))
    if ok:
        p[ok] = model.probabilities([ev[i] for i in ok])
    return Hypotheses(bank=bank, candidates=cands, evidence=ev, probabilities=p, angle_range_deg=ar,
                      eligible=why, line_tol_px=line_tolerance_px(frame.shape))
