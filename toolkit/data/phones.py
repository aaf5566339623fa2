"""Phone inventories, label normalisation and viseme classes.

The default inventory is ARPAbet without stress (39 phones) plus ``SIL`` (silence) and
``SP`` (short pause): 41 labels. Labels are upper case. ``normalise_label`` maps what
aligners and dictionaries write onto it:

============================  ===========  ==========================================
label as written              becomes      why
============================  ===========  ==========================================
``AH0``, ``ah1``, ``Ah2``     ``AH``       stress digits and case are dropped
``sil``, ``sil``, ``<sil>``,  ``SIL``      silence as written by MFA, HTK, Kaldi, ...
``silence``, ``h#``, ``pau``
empty label, ``""``           ``SIL``      MFA leaves inter-word silence unlabelled
``sp``, ``<sp>``              ``SP``       short (inter-word) pause
``spn``, ``<unk>``            ``SP``       spoken noise / unknown word: no phone identity,
                                           treated like a pause so it never gets a
                                           speech viseme it may not have
============================  ===========  ==========================================

Anything else that is not in the inventory is an error, never a silent substitution.

:data:`POCKETSPHINX_PHONES` maps the phone set of pocketsphinx's US English acoustic model
(the forced aligner, :mod:`toolkit.speech.align`) onto the default inventory:

============================  ===========  ==========================================
pocketsphinx phone            becomes      why
============================  ===========  ==========================================
the 39 ARPAbet phones         the same     CMUdict's phone set without stress, as ours
``SIL`` (``<s>``, ``</s>``,   ``SIL`` or   silence: ``SIL`` before the first word, after
``<sil>``)                    ``SP``       the last and at punctuation; ``SP`` between
                                           words elsewhere (as espeak-ng's pauses)
``+NSN+`` (``[NOISE]``)       ``SP``       noise: no phone identity, like a pause
``+SPN+`` (``[SPEECH]``)      ``SP``       spoken noise, as ``spn`` above
============================  ===========  ==========================================
"""

from __future__ import annotations

import re

#: ARPAbet without stress, as used by CMUdict (39 phones).
ARPABET = (
    "AA", "AE", "AH", "AO", "AW", "AY", "B", "CH", "D", "DH", "EH", "ER", "EY", "F", "G",
    "HH", "IH", "IY", "JH", "K", "L", "M", "N", "NG", "OW", "OY", "P", "R", "S", "SH", "T",
    "TH", "UH", "UW", "V", "W", "Y", "Z", "ZH",
)
SILENCE = "SIL"
SHORT_PAUSE = "SP"
#: The default inventory: ARPAbet + silence + short pause (41 labels).
DEFAULT_INVENTORY = ARPABET + (SILENCE, SHORT_PAUSE)

#: Aligner spellings of non-speech segments (matched case-insensitively).
ALIASES = {
    "": SILENCE,
    "sil": SILENCE,
    "<sil>": SILENCE,
    "silence": SILENCE,
    "h#": SILENCE,
    "pau": SILENCE,
    "sp": SHORT_PAUSE,
    "<sp>": SHORT_PAUSE,
    "spn": SHORT_PAUSE,
    "<unk>": SHORT_PAUSE,
}

#: pocketsphinx's en-us phone -> inventory label (``SIL`` is decided by position, see above).
POCKETSPHINX_PHONES = {**{p: p for p in ARPABET}, "SIL": SILENCE, "+NSN+": SHORT_PAUSE,
                       "+SPN+": SHORT_PAUSE}

#: Viseme classes (for colouring plots and for the built-in speaker's articulation targets).
VISEMES = {
    "silence": (SILENCE, SHORT_PAUSE),
    "bilabial": ("P", "B", "M"),
    "labiodental": ("F", "V"),
    "dental": ("TH", "DH"),
    "alveolar": ("T", "D", "N", "L", "S", "Z"),
    "postalveolar": ("SH", "ZH", "CH", "JH", "R"),
    "velar": ("K", "G", "NG", "HH", "Y"),
    "rounded": ("UW", "UH", "OW", "OY", "W", "AO"),
    "open": ("AA", "AE", "AH", "AW", "AY"),
    "spread": ("IY", "IH", "EY", "EH", "ER"),
}
PHONE_TO_VISEME = {p: v for v, ps in VISEMES.items() for p in ps}

_STRESS = re.compile(r"^([A-Za-z]+)[012]$")


def normalise_label(label: str, inventory=DEFAULT_INVENTORY) -> str:
    """Return the inventory label for ``label`` as an aligner or dictionary wrote it.

    Raises ``KeyError`` (with the label) when it has no place in the inventory; readers turn
    that into an error naming the file and line.
    """
    raw = label.strip().strip('"')
    low = raw.lower()
    if low in ALIASES and ALIASES[low] in inventory:
        return ALIASES[low]
    m = _STRESS.match(raw)
    if m:
        raw = m.group(1)
    up = raw.upper()
    if up in inventory:
        return up
    if raw in inventory:  # a corpus inventory with case-sensitive labels
        return raw
    raise KeyError(label)


def viseme_of(phone: str) -> str:
    """The viseme class of ``phone`` (``'other'`` for a phone of a custom inventory)."""
    return PHONE_TO_VISEME.get(phone, "other")
