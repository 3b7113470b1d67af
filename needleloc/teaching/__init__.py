"""Helpers for teaching notebooks 3-7: widget callbacks, figures and exercise checkers.

``needleloc.teaching.gabor``          notebook 3 (the Gabor filter)
``needleloc.teaching.localization``   notebook 4 (localization step by step)
``needleloc.teaching.walkthrough``    thin plotting helpers of the step-by-step cells of notebooks 3 and 4
``needleloc.teaching.tracking``       notebook 5 (sequences and tracking)
``needleloc.teaching.realtime``       notebook 6 (real time)
``needleloc.teaching.evaluation``     notebook 7 (evaluation)

:class:`Check`, :func:`check_number`, :class:`Explorer` and :func:`signature`
are shared with phantomkit's notebooks (:mod:`phantomkit.teaching`).
"""

from phantomkit.teaching import (Check, Explorer, as_number, check_choice, check_number, display_bundle,
                                 first_mistake, near, not_answered, signature)

__all__ = ["Check", "Explorer", "as_number", "check_choice", "check_number", "display_bundle",
           "first_mistake", "near", "not_answered", "signature"]
