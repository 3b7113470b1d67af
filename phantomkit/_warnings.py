"""Warning classes of phantomkit (no imports, so that ``import phantomkit`` stays fast)."""


class ValidityWarning(UserWarning):
    """An input lies outside the range over which a model was fitted.

    The result is an extrapolation; it is returned, but may be inaccurate.
    """


class PlausibilityWarning(UserWarning):
    """An input is possible but almost certainly a mistake.

    Examples: an amplitude ratio above 1 for an attenuation (the sample
    would amplify the wave), a tank delay that gives 9.9 m/s, a temperature
    given as ``True``. The result is returned unchanged; the message names
    the input and the likely slip (a unit, a sign, swapped recordings).
    """
