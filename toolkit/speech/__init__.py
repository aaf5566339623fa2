"""Speech: the text-to-speech front end (:mod:`toolkit.speech.tts`, espeak-ng) and the forced
aligner (:mod:`toolkit.speech.align`, pocketsphinx), used by both ingest and animate."""
