"""The animation pipeline's text-to-speech front end: espeak-ng audio with phone timings.

The engine lives in :mod:`toolkit.speech.tts` (ingest uses it too, for letter-to-sound); this
module is its name in the animation stage. :func:`synthesize_stream` is the incremental form
(phones and audio as espeak-ng produces them), for streaming animation.
"""

from toolkit.speech.tts import (  # noqa: F401 - re-exported
    CHUNK_CHARS,
    ESPEAK_TO_ARPABET,
    SpeechChunk,
    TTSResult,
    pronounce,
    synthesize,
    synthesize_stream,
    write_wav,
)

__all__ = ["CHUNK_CHARS", "ESPEAK_TO_ARPABET", "SpeechChunk", "TTSResult", "pronounce",
           "synthesize", "synthesize_stream", "write_wav"]
