"""The built-in speaker: a procedural talking mouth, so the toolkit runs with no data.

``make_corpus`` writes a complete mouth database: sentences from the project's grammar
(:mod:`.text`), CMUdict pronunciations, a duration model with speaking-rate variation
(:mod:`.durations`), Cohen-Massaro coarticulation over viseme targets
(:mod:`.articulation`), OpenCV rendering with a nonlinear appearance and the nuisances of
real recordings (:mod:`.render`), and a full-face background sequence
(:mod:`.background`). ``render_mouth`` renders mouths of any articulation.
"""

from toolkit.speaker.articulation import (
           ARTICULATION_NAMES,
           NEUTRAL,
           phone_targets,
           trajectory,
)
from toolkit.speaker.background import render_background
from toolkit.speaker.corpus import make_corpus
from toolkit.speaker.render import mouth_shape, render_mouth

__all__ = ["make_corpus", "render_mouth", "render_background", "mouth_shape",
           "trajectory", "phone_targets", "ARTICULATION_NAMES", "NEUTRAL"]
