"""The animation pipeline's text-to-speech front end: espeak-ng audio with phone timings.

The engine lives in :mod:`toolkit.speech.tts` (ingest uses it too, for letter-to-sound); this
module is its name in the animation stage.
"""

from toolkit.speech.tts import (  # noqa: F401 - re-exported
    CHUNK_CHARS,
    ESPEAK_TO_ARPABET,
    TTSResult,
    pronounce,
    synthesize,
    write_wav,
)

__all__ = ["CHUNK_CHARS", "ESPEAK_TO_ARPABET", "TTSResult", "pronounce", "synthesize",
           "write_wav"]
