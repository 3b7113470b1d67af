"""needleloc: needle localization in 2D B-mode ultrasound images.

Follows chapter IV of the source thesis, one module per pipeline stage:

io        reading and validating images (``as_gray_u8``, ``read_image``)
synth     fast synthetic B-mode images with a needle, for tests and teaching
gabor     Gabor kernel and line filter (eqs. 8-12), filter bank (Fig. 10)
angle     insertion angle: automatic search, and the quadrant method (eq. 13)
threshold median 7x7, Otsu, entropy-tuned threshold (eqs. 21-26), morphology
ransac    RANSAC line fit of the needle axis
roi       region of interest around the axis (eq. 20)
tipmap    tip probability map (eqs. 27-33)
locate    the whole localizer: ``locate(image) -> Localization``
compare   Frangi vesselness, variance map, fixed thresholds (Fig. 8)
overlay   drawing results over the image
evaluate  accuracy against a ground-truth file
reference the source thesis' reference figures (data/thesis_reference.json)
cli       the ``needleloc`` command (locate, evaluate, bench)

Coordinates: x = column, y = row (down), origin at the centre of the top-left
pixel; ``angle_deg = atan2(dy, dx) mod 180`` of the shaft direction.
"""

from needleloc.io import ImageReadError, as_gray_u8, read_image
from needleloc.locate import Localization, locate

__version__ = "0.1.0"

__all__ = ["ImageReadError", "Localization", "as_gray_u8", "locate", "read_image", "__version__"]
