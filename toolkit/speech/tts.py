"""Text to speech front end: espeak-ng gives the audio and every phone with its timing, and
(:func:`pronounce`) a pronunciation for any word, by its letter-to-sound rules.

espeak-ng is called through its C library (``libespeak-ng``, shipped with its data by the
PyPI package ``espeakng-loader``, so no system package is needed) with ctypes. Every function
used has its argument and return types declared: ctypes' default (``int`` for everything)
truncates pointers and crashed here.

One synchronous ``espeak_Synth`` call per chunk of text delivers, through a callback, both the
audio samples and the synthesis events. With ``espeakINITIALIZE_PHONEME_EVENTS`` the events
include one ``espeakEVENT_PHONEME`` per phoneme with its start as a sample index into the
audio of that call. A phone lasts from its start to the next phone's start, and the last one
to the end of the audio, so the durations add up *exactly* to the audio length. (espeak-ng's
output of one text varies between calls by a few samples per phoneme, well under a
millisecond; each result is self-consistent.)

espeak-ng names its phonemes with its own ASCII mnemonics (``'0`` is the stressed LOT vowel,
``@L`` a syllabic l, ...). :data:`ESPEAK_TO_ARPABET` maps those of the ``en-us`` (and ``en``)
phoneme table onto the database inventory (ARPAbet without stress, ``SIL``, ``SP``):

=====================================  ===============================================
espeak-ng mnemonic                     inventory label(s)
=====================================  ===============================================
stress marks ``' , % =`` in front      dropped (the inventory has no stress)
``_:`` ``_::`` (clause/sentence pause) ``SIL``
``_`` ``_!`` ``_|`` ``_;_`` ``||``     ``SP`` (short pauses between words/clauses)
``@ @2 @5 @- @# a# a2 a#2 V 02``       ``AH``
``3 3:``                               ``ER``
``a aa``                               ``AE``
``A: A# A~ 0 0#``                      ``AA`` (the American LOT and PALM vowels)
``O O: O2 O~``                         ``AO``
``E E# E2 e#``                         ``EH``
``e e:``                               ``EY``
``I I2 I# I2#``                        ``IH``
``i i:``                               ``IY`` (``i`` is the final vowel of *happy*)
``U`` / ``u u:``                       ``UH`` / ``UW``
``o o: oU oU#``                        ``OW``
``aU aI eI OI``                        ``AW AY EY OY``
``A@ O@ o@ e@ i@3 U@ IR VR``           vowel + ``R`` (r-coloured vowels, e.g. *car*)
``i@`` ``aI@`` ``aI3`` ``aU@``         ``IY AH``, ``AY AH``, ``AY ER``, ``AW ER``
``@L l-`` / ``m- n- N-``               ``AH L`` / ``AH M``, ``AH N``, ``AH NG`` (syllabic)
``p b t d k g``                        ``P B T D K G``
``t# t2 ?``                            ``T`` (flap, unreduced t, glottal stop as in
                                       *button*: CMUdict writes T)
``d#``                                 ``D``
``tS tS; dZ dZ;``                      ``CH``, ``JH``
``f v T D s z S Z h``                  ``F V TH DH S Z SH ZH HH``
``z# z/2`` / ``w#`` / ``C`` / ``x``    ``Z`` / ``W`` (the *wh* of *which*) / ``HH`` / ``K``
``m n N l r r- r/ w j``                ``M N NG L R R R W Y``
``;``                                  joined to the previous phone: a palatal glide
                                       espeak inserts between a front vowel and a
                                       vowel (*we are*), not a phoneme of the word
=====================================  ===============================================

A mnemonic two labels map to gets its duration split in half between them. Consecutive equal
labels are merged into one interval (the r-coloured vowel of *far away* followed by espeak's
linking ``r-`` gives one ``R``). Audio before the first phone is ``SIL``. A phoneme without a
mapping (another language's phoneme, say) is a :class:`~toolkit.errors.ToolkitError` that
names it and shows the text around it.
"""

from __future__ import annotations

import ctypes
import re
import threading
from dataclasses import dataclass

import numpy as np

from toolkit.data.phones import DEFAULT_INVENTORY, SHORT_PAUSE, SILENCE
from toolkit.errors import ToolkitError

# --- the mapping table (documented in the module docstring) --------------------------
_ONE = {
    "_:": "SIL", "_::": "SIL",
    "_": "SP", "_!": "SP", "_|": "SP", "_;_": "SP", "||": "SP",
    "@": "AH", "@2": "AH", "@5": "AH", "@-": "AH", "@#": "AH", "a#": "AH", "a2": "AH",
    "a#2": "AH", "V": "AH", "02": "AH",
    "3": "ER", "3:": "ER",
    "a": "AE", "aa": "AE",
    "A:": "AA", "A#": "AA", "A~": "AA", "0": "AA", "0#": "AA",
    "O": "AO", "O:": "AO", "O2": "AO", "O~": "AO",
    "E": "EH", "E#": "EH", "E2": "EH", "e#": "EH",
    "e": "EY", "e:": "EY",
    "I": "IH", "I2": "IH", "I#": "IH", "I2#": "IH",
    "i": "IY", "i:": "IY",
    "U": "UH", "u": "UW", "u:": "UW",
    "o": "OW", "o:": "OW", "oU": "OW", "oU#": "OW",
    "aU": "AW", "aI": "AY", "eI": "EY", "OI": "OY",
    "p": "P", "b": "B", "t": "T", "d": "D", "k": "K", "g": "G",
    "t#": "T", "t2": "T", "?": "T", "d#": "D",
    "tS": "CH", "tS;": "CH", "dZ": "JH", "dZ;": "JH",
    "f": "F", "v": "V", "T": "TH", "D": "DH", "s": "S", "z": "Z", "S": "SH", "Z": "ZH",
    "h": "HH", "z#": "Z", "z/2": "Z", "w#": "W", "C": "HH", "x": "K",
    "m": "M", "n": "N", "N": "NG", "l": "L", "r": "R", "r-": "R", "r/": "R", "w": "W",
    "j": "Y",
}
_TWO = {
    "A@": ("AA", "R"), "O@": ("AO", "R"), "o@": ("AO", "R"), "e@": ("EH", "R"),
    "i@3": ("IH", "R"), "U@": ("UH", "R"), "IR": ("IH", "R"), "VR": ("AH", "R"),
    "i@": ("IY", "AH"), "aI@": ("AY", "AH"), "aI3": ("AY", "ER"), "aU@": ("AW", "ER"),
    "@L": ("AH", "L"), "l-": ("AH", "L"), "m-": ("AH", "M"), "n-": ("AH", "N"),
    "N-": ("AH", "NG"),
}
#: espeak-ng (en-us) phoneme mnemonic -> tuple of inventory labels; ``()`` joins the
#: phoneme to the previous phone.
ESPEAK_TO_ARPABET: dict = {**{k: (v,) for k, v in _ONE.items()}, **_TWO, ";": ()}

_STRESS_MARKS = "',%="

# --- espeak-ng's C API (speak_lib.h) --------------------------------------------------
_AUDIO_OUTPUT_SYNCHRONOUS = 2
_INITIALIZE_PHONEME_EVENTS = 0x0001
_POS_CHARACTER = 1
_CHARS_UTF8 = 1
_EVENT_LIST_TERMINATED = 0
_EVENT_PHONEME = 7
_RATE = 1  # espeakRATE: words per minute
_EE_OK = 0

#: Text longer than this (characters) is synthesised in sentence-sized chunks.
CHUNK_CHARS = 400


class _EventId(ctypes.Union):
    _fields_ = [("number", ctypes.c_int), ("name", ctypes.c_char_p),
                ("string", ctypes.c_char * 8)]


class _Event(ctypes.Structure):
    """``espeak_EVENT``: for phoneme events ``sample`` is the start in samples."""

    _fields_ = [("type", ctypes.c_int), ("unique_identifier", ctypes.c_uint),
                ("text_position", ctypes.c_int), ("length", ctypes.c_int),
                ("audio_position", ctypes.c_int), ("sample", ctypes.c_int),
                ("user_data", ctypes.c_void_p), ("id", _EventId)]


_CALLBACK = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.POINTER(ctypes.c_short), ctypes.c_int,
                             ctypes.POINTER(_Event))

_lock = threading.Lock()
_engine = None  # (lib, sample_rate, callback) once initialised; espeak-ng is process-global


class _Collector:
    """Where the callback puts what one ``espeak_Synth`` call produces."""

    def __init__(self):
        self.chunks, self.events = [], []


_current = _Collector()


def _on_synth(wav, n, events):
    # Runs inside espeak_Synth; copies because espeak reuses its buffer after returning.
    if n > 0 and wav:
        _current.chunks.append(np.ctypeslib.as_array(wav, shape=(n,)).copy())
    i = 0
    while events[i].type != _EVENT_LIST_TERMINATED:
        e = events[i]
        if e.type == _EVENT_PHONEME:
            _current.events.append((int(e.sample), int(e.text_position),
                                    e.id.string.decode("latin-1")))
        i += 1
    return 0  # 0: continue synthesis


def _load():
    """Load and initialise libespeak-ng once per process; return (lib, sample_rate)."""
    global _engine
    if _engine is not None:
        return _engine
    try:
        import espeakng_loader
    except ImportError:  # pragma: no cover - a declared dependency
        from toolkit.errors import MissingDependencyError

        raise MissingDependencyError("espeakng-loader", "tts", "the TTS front end") from None
    lib = ctypes.CDLL(espeakng_loader.get_library_path())
    lib.espeak_Initialize.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_char_p, ctypes.c_int]
    lib.espeak_Initialize.restype = ctypes.c_int
    lib.espeak_SetSynthCallback.argtypes = [_CALLBACK]
    lib.espeak_SetSynthCallback.restype = None
    lib.espeak_SetVoiceByName.argtypes = [ctypes.c_char_p]
    lib.espeak_SetVoiceByName.restype = ctypes.c_int
    lib.espeak_SetParameter.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int]
    lib.espeak_SetParameter.restype = ctypes.c_int
    lib.espeak_GetParameter.argtypes = [ctypes.c_int, ctypes.c_int]
    lib.espeak_GetParameter.restype = ctypes.c_int
    lib.espeak_Synth.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_uint, ctypes.c_int,
                                 ctypes.c_uint, ctypes.c_uint, ctypes.POINTER(ctypes.c_uint),
                                 ctypes.c_void_p]
    lib.espeak_Synth.restype = ctypes.c_int
    lib.espeak_Synchronize.argtypes = []
    lib.espeak_Synchronize.restype = ctypes.c_int
    data = espeakng_loader.get_data_path().encode()
    sr = lib.espeak_Initialize(_AUDIO_OUTPUT_SYNCHRONOUS, 0, data, _INITIALIZE_PHONEME_EVENTS)
    if sr <= 0:
        raise ToolkitError(f"espeak-ng failed to initialise with its data at {data.decode()} "
                           f"(code {sr}); reinstall the package espeakng-loader")
    callback = _CALLBACK(_on_synth)  # kept referenced: espeak calls it after we return
    lib.espeak_SetSynthCallback(callback)
    default_rate = lib.espeak_GetParameter(_RATE, 0)
    _engine = (lib, int(sr), callback, default_rate)
    return _engine


@dataclass
class TTSResult:
    """Audio and its phone segmentation.

    Attributes
    ----------
    audio : ndarray of shape (n_samples,), int16
        Mono speech.
    sample_rate : int
        Samples per second (22050 for espeak-ng).
    phones : list of str
        Inventory labels, one per interval.
    starts, durations : ndarray of shape (n_phones,), float
        Interval starts and lengths in seconds; ``starts[0] == 0`` and
        ``durations.sum() == len(audio) / sample_rate``.
    text : str
    """

    audio: np.ndarray
    sample_rate: int
    phones: list
    starts: np.ndarray
    durations: np.ndarray
    text: str = ""

    @property
    def duration(self) -> float:
        """Length of the audio in seconds."""
        return len(self.audio) / self.sample_rate

    def alignment(self):
        """The phones as a :class:`toolkit.data.alignment.Alignment`."""
        from toolkit.data.alignment import Alignment

        return Alignment(self.starts, self.starts + self.durations, self.phones,
                         source=f"tts: {self.text[:40]!r}")


def _context(text: str, pos: int, width: int = 20) -> str:
    lo, hi = max(0, pos - width), min(len(text), pos + width)
    return ("..." if lo else "") + text[lo:hi] + ("..." if hi < len(text) else "")


def _map_events(events, n_samples, text, inventory, voice: str = "en-us"):
    """(start sample, text position, mnemonic) events -> (labels, start samples, end samples).

    Durations come from consecutive starts, so the intervals tile ``[0, n_samples)``.
    """
    labels, bounds = [], []  # bounds: (start, end) samples, integers
    starts = [min(max(s, 0), n_samples) for s, _, _ in events]
    starts = np.maximum.accumulate(np.asarray(starts, dtype=np.int64)) if starts else starts
    for k, (_, pos, name) in enumerate(events):
        s = int(starts[k])
        e = int(starts[k + 1]) if k + 1 < len(events) else n_samples
        bare = name.lstrip(_STRESS_MARKS) or name
        if bare not in ESPEAK_TO_ARPABET:
            raise ToolkitError(
                f"espeak-ng phoneme {bare!r} (voice {voice!r}, in "
                f"{_context(text, max(pos - 1, 0))!r}) has no mapping to the phone inventory; "
                "the table toolkit.speech.tts.ESPEAK_TO_ARPABET covers the en-us and en voices: "
                "add the phoneme there or rephrase the text"
            )
        parts = ESPEAK_TO_ARPABET[bare]
        if not parts:  # a glide joined to the previous phone
            if bounds:
                bounds[-1] = (bounds[-1][0], e)
                continue
            parts = (SILENCE,)
        cut = [s + (e - s) * j // len(parts) for j in range(len(parts) + 1)]
        for j, lab in enumerate(parts):
            if lab not in inventory:
                raise ToolkitError(f"TTS phone {lab!r} (espeak-ng {bare!r}) is not in the "
                                   f"phone inventory {list(inventory)}")
            labels.append(lab)
            bounds.append((cut[j], cut[j + 1]))
    if not bounds or bounds[0][0] > 0:
        labels.insert(0, SILENCE)
        bounds.insert(0, (0, bounds[0][0] if bounds else n_samples))
    bounds[-1] = (bounds[-1][0], n_samples)
    # merge equal neighbours and drop empty intervals (e.g. espeak's final zero-length pause)
    out_l, out_b = [], []
    for lab, (s, e) in zip(labels, bounds):
        if e <= s and out_b:
            continue
        if out_l and out_l[-1] == lab:
            out_b[-1] = (out_b[-1][0], e)
        else:
            out_l.append(lab)
            out_b.append((s, e))
    if out_b and out_b[0][1] <= out_b[0][0] and len(out_b) > 1:  # an empty first interval
        out_l.pop(0)
        out_b.pop(0)
        out_b[0] = (0, out_b[0][1])
    return out_l, out_b


def _chunks(text: str, limit: int = CHUNK_CHARS) -> list:
    """Split ``text`` at sentence ends (then commas, then spaces) into pieces <= ``limit``."""
    if len(text) <= limit:
        return [text]
    pieces = []
    for sentence in re.split(r"(?<=[.!?;:])\s+", text):
        while len(sentence) > limit:
            cut = max(sentence.rfind(", ", 0, limit), sentence.rfind(" ", 0, limit))
            cut = cut + 1 if cut > 0 else limit
            pieces.append(sentence[:cut])
            sentence = sentence[cut:].lstrip()
        if pieces and len(pieces[-1]) + 1 + len(sentence) <= limit:
            pieces[-1] = pieces[-1] + " " + sentence
        elif sentence:
            pieces.append(sentence)
    return [p for p in pieces if p.strip()]


def _synth_one(lib, text: str):
    """Audio (int16) and phoneme events of one ``espeak_Synth`` call."""
    global _current
    _current = _Collector()
    data = text.encode("utf-8")
    buf = ctypes.create_string_buffer(data)
    rc = lib.espeak_Synth(buf, len(data) + 1, 0, _POS_CHARACTER, 0, _CHARS_UTF8, None, None)
    if rc != _EE_OK:
        raise ToolkitError(f"espeak-ng could not synthesise {_context(text, 0)!r} (code {rc})")
    lib.espeak_Synchronize()
    audio = (np.concatenate(_current.chunks) if _current.chunks
             else np.zeros(0, dtype=np.int16)).astype(np.int16, copy=False)
    return audio, list(_current.events)


def synthesize(text: str, voice: str = "en-us", rate: int | None = None,
               inventory=DEFAULT_INVENTORY, progress: bool | None = None) -> TTSResult:
    """Speak ``text`` with espeak-ng; return the audio and its phones with timings.

    Parameters
    ----------
    text : str
        What to say. Text longer than :data:`CHUNK_CHARS` characters is synthesised in
        sentence-sized chunks (with a progress bar on a terminal) and joined.
    voice : str
        espeak-ng voice name; the phoneme mapping covers ``en-us`` and ``en``.
    rate : int, optional
        Speaking rate in words per minute (espeak-ng's default, 175, if None).
    inventory : sequence of str
        The phone inventory labels must belong to.
    progress : bool, optional
        Force the progress bar on or off (default: on for long text on a terminal).

    Returns
    -------
    TTSResult
        ``durations`` add up exactly to the audio length.

    Raises
    ------
    ToolkitError
        Empty text, text with no pronounceable words, an unknown voice, a rate outside
        80..450, or a phoneme without a mapping (named, with the text around it).
    """
    if not isinstance(text, str) or not text.strip():
        raise ToolkitError("nothing to say: the text is empty; give a sentence, e.g. "
                           "--text \"We are working on facial animation\"")
    text = " ".join(text.split())
    if rate is not None and not 80 <= int(rate) <= 450:
        raise ToolkitError(f"speaking rate {rate} words per minute is outside 80..450")
    with _lock:
        lib, sr, _, default_rate = _load()
        if lib.espeak_SetVoiceByName(voice.encode()) != _EE_OK:
            raise ToolkitError(f"espeak-ng has no voice {voice!r}; try 'en-us' or 'en'")
        lib.espeak_SetParameter(_RATE, int(rate) if rate is not None else default_rate, 0)
        pieces = _chunks(text)
        if len(pieces) > 1 or progress:
            from toolkit.progress import progress as bar

            pieces_it = bar(pieces, desc="speech", unit="chunk",
                            show=progress)
        else:
            pieces_it = pieces
        audios, labels, bounds, offset = [], [], [], 0
        for piece in pieces_it:
            audio, events = _synth_one(lib, piece)
            lab, bnd = _map_events(events, len(audio), piece, inventory, voice)
            audios.append(audio)
            for lb, (s, e) in zip(lab, bnd):
                if labels and labels[-1] == lb:
                    bounds[-1] = (bounds[-1][0], e + offset)
                else:
                    labels.append(lb)
                    bounds.append((s + offset, e + offset))
            offset += len(audio)
    if not any(lb not in (SILENCE, SHORT_PAUSE) for lb in labels):
        raise ToolkitError(f"no pronounceable words in {_context(text, 0)!r}: espeak-ng "
                           "produced only silence; give text with words")
    b = np.asarray(bounds, dtype=np.int64)
    return TTSResult(audio=np.concatenate(audios), sample_rate=sr, phones=labels,
                     starts=b[:, 0] / sr, durations=(b[:, 1] - b[:, 0]) / sr, text=text)


def pronounce(word: str, voice: str = "en-us", inventory=DEFAULT_INVENTORY) -> list:
    """espeak-ng's pronunciation of ``word`` (its letter-to-sound rules for words it does not
    know), as inventory labels without pauses.

    Raises
    ------
    ToolkitError
        The word has nothing espeak-ng pronounces, or a phoneme without a mapping.
    """
    spoken = synthesize(word, voice=voice, inventory=inventory)
    return [p for p in spoken.phones if p not in (SILENCE, SHORT_PAUSE)]


def write_wav(path, audio: np.ndarray, sample_rate: int) -> None:
    """Write mono ``audio`` (int16, or float in [-1, 1]) as a 16-bit WAV file, atomically."""
    import wave

    from toolkit.files import atomic_path

    a = np.asarray(audio)
    if a.dtype.kind == "f":
        a = np.clip(np.round(a * 32767.0), -32768, 32767)
    a = a.astype("<i2")
    with atomic_path(path, suffix=".wav.tmp") as tmp:
        with wave.open(str(tmp), "wb") as w:
            w.setnchannels(1)
            w.setsampwidth(2)
            w.setframerate(int(sample_rate))
            w.writeframes(a.tobytes())


# --- incremental synthesis: phones and audio as espeak-ng produces them -----------------
@dataclass
class SpeechChunk:
    """What a streamed synthesis has produced since the previous chunk.

    Attributes
    ----------
    audio : ndarray of shape (n,), int16
        New samples (they continue the previous chunks' audio).
    phones : list of str
        Phones whose interval is now final (it can neither grow nor merge any more).
    durations : ndarray of shape (len(phones),), float
        Their durations in seconds (samples / sample_rate, as :func:`synthesize` gives them).
    sample_rate : int
    final : bool
        The last chunk: every phone has been given, and the durations add up exactly to the
        audio's length.
    """

    audio: np.ndarray
    phones: list
    durations: np.ndarray
    sample_rate: int
    final: bool = False


class _Joiner:
    """Intervals (label, start, end) in samples -> those that can no longer merge."""

    def __init__(self):
        self.pending = None
        self.out = []

    def add(self, label, s, e):
        p = self.pending
        if p is not None and e <= p[2]:
            return  # already covered
        if p is not None and (p[0] == label or s < p[2]):
            self.pending = (p[0], p[1], e)  # equal labels merge, as synthesize merges them
            return
        if p is not None:
            self.out.append(p)
        self.pending = (label, s, e)

    def take(self, flush=False):
        if flush and self.pending is not None:
            self.out.append(self.pending)
            self.pending = None
        out, self.out = self.out, []
        return out


class _QueueList:
    """A list-like ``append`` that forwards to a queue (the callback's collector)."""

    def __init__(self, q, kind):
        self.q, self.kind = q, kind

    def append(self, item):
        self.q.put((self.kind, item))


def synthesize_stream(text: str, voice: str = "en-us", rate: int | None = None,
                      inventory=DEFAULT_INVENTORY):
    """Speak ``text`` with espeak-ng, yielding :class:`SpeechChunk` objects as the engine
    produces audio and phoneme events, long before the whole text is synthesised.

    espeak-ng runs in a background thread (one ``espeak_Synth`` call per piece of
    :data:`CHUNK_CHARS`, as :func:`synthesize`); its callback hands over each buffer of
    audio with its phoneme events. A phone is given once its interval is final: its end is
    the next phoneme's start, and it cannot merge with the next phone (equal labels merge,
    as in :func:`synthesize`, whose phones, durations and mapping the stream reproduces).

    Raises
    ------
    ToolkitError
        As :func:`synthesize` (raised from the generator, before or while it yields).
    """
    import queue

    if not isinstance(text, str) or not text.strip():
        raise ToolkitError("nothing to say: the text is empty; give a sentence, e.g. "
                           "--text \"We are working on facial animation\"")
    text = " ".join(text.split())
    if rate is not None and not 80 <= int(rate) <= 450:
        raise ToolkitError(f"speaking rate {rate} words per minute is outside 80..450")
    inventory = tuple(inventory)
    q: queue.Queue = queue.Queue()
    pieces = _chunks(text)
    stop = threading.Event()

    def work():
        global _current
        try:
            with _lock:
                lib, sr, _, default_rate = _load()
                if lib.espeak_SetVoiceByName(voice.encode()) != _EE_OK:
                    raise ToolkitError(f"espeak-ng has no voice {voice!r}; try 'en-us' or 'en'")
                lib.espeak_SetParameter(_RATE, int(rate) if rate is not None else default_rate,
                                        0)
                q.put(("rate", sr))
                for k, piece in enumerate(pieces):
                    if stop.is_set():
                        break
                    col = _Collector()
                    col.chunks, col.events = _QueueList(q, "audio"), _QueueList(q, "event")
                    _current = col
                    data = piece.encode("utf-8")
                    buf = ctypes.create_string_buffer(data)
                    rc = lib.espeak_Synth(buf, len(data) + 1, 0, _POS_CHARACTER, 0, _CHARS_UTF8,
                                          None, None)
                    if rc != _EE_OK:
                        raise ToolkitError(f"espeak-ng could not synthesise "
                                           f"{_context(piece, 0)!r} (code {rc})")
                    lib.espeak_Synchronize()
                    q.put(("piece_end", k))
            q.put(("done", None))
        except BaseException as e:  # noqa: BLE001 - handed to the consumer
            q.put(("error", e))

    thread = threading.Thread(target=work, name="espeak-stream", daemon=True)
    thread.start()
    sr = None
    joiner = _Joiner()
    offset = 0          # samples of the pieces before the current one
    events, n_piece, k_piece = [], 0, 0
    fed_to = 0          # global sample the joiner has been fed up to
    spoken = False
    held = None         # an item taken from the queue too early, handled next
    try:
        while True:
            kind, item = held if held is not None else q.get()
            held = None
            if kind == "error":
                raise item
            if kind == "rate":
                sr = item
                continue
            if kind == "event":
                events.append(item)
                continue
            if kind == "done":
                return
            audio = np.zeros(0, np.int16)
            end_piece = kind == "piece_end"
            if kind == "audio":
                audio = np.asarray(item).astype(np.int16, copy=False)
                n_piece += len(audio)
                # the events of a buffer come with it (the callback queues both): take them
                while held is None:
                    try:
                        nxt = q.get_nowait()
                    except queue.Empty:
                        break
                    if nxt[0] == "event":
                        events.append(nxt[1])
                    else:
                        held = nxt
            if events or end_piece:
                piece = pieces[k_piece]
                lab, bnd = (_map_events(events, n_piece, piece, inventory, voice) if events
                            else ([SILENCE], [(0, n_piece)]))
                if end_piece:
                    limit = n_piece
                else:
                    # intervals ending at the last phoneme's start are final; its own is not
                    starts = np.maximum.accumulate([min(max(e[0], 0), n_piece) for e in events])
                    limit = int(starts[-1])
                for lb, (s0, e0) in zip(lab, bnd):
                    if e0 <= limit and offset + e0 > fed_to and e0 > s0:
                        joiner.add(lb, offset + s0, offset + e0)
                        fed_to = offset + e0
            last = end_piece and k_piece == len(pieces) - 1
            if end_piece:
                offset += n_piece
                events, n_piece = [], 0
                k_piece += 1
            got = joiner.take(flush=last)
            spoken = spoken or any(g[0] not in (SILENCE, SHORT_PAUSE) for g in got)
            if last and not spoken:
                raise ToolkitError(f"no pronounceable words in {_context(text, 0)!r}: "
                                   "espeak-ng produced only silence; give text with words")
            if len(audio) or got or last:
                yield SpeechChunk(audio=audio, phones=[g[0] for g in got],
                                  durations=np.array([(g[2] - g[1]) / sr for g in got]),
                                  sample_rate=sr, final=last)
            if last:
                return
    finally:
        stop.set()
        if thread.is_alive():
            # drain so that the worker is never blocked, then let it finish its piece
            thread.join(timeout=30)
