"""Phone alignments: read what forced aligners write, validate it, sample it at a frame rate,
and write it back as TextGrid, HTK or CSV.

Three formats give the same in-memory :class:`Alignment`:

* Praat TextGrid, long ("verbose") and short text forms, UTF-8 or UTF-16, as written by
  Praat and the Montreal Forced Aligner. The phone tier is the one named ``phones`` (MFA's
  name; ``phone`` and any case also match), or the only interval tier, or the one asked for.
* HTK label files: ``start end label`` per line, times in units of 100 ns.
* CSV: ``start,end,phone`` per line, times in seconds, an optional header line.

:func:`textgrid` writes interval tiers (the forced aligner's ``words`` and ``phones``) as a
TextGrid that Praat and these readers open.

Labels are normalised by :func:`toolkit.data.phones.normalise_label` (stress digits, case, the
aligner spellings of silence and pauses). Every malformed input raises
:class:`~toolkit.errors.AlignmentError` naming the file and the line or interval.
"""

from __future__ import annotations

import csv
import io
import math
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from toolkit.data.phones import DEFAULT_INVENTORY, normalise_label
from toolkit.errors import AlignmentError

#: Two intervals closer than this (seconds) are treated as touching (float round-off).
TOLERANCE = 1e-4
HTK_UNITS_PER_SECOND = 10_000_000


@dataclass
class Alignment:
    """A contiguous sequence of phone intervals starting at time 0.

    Attributes
    ----------
    starts, ends : ndarray of shape (n_intervals,)
        Interval bounds in seconds; ``starts[0] == 0`` and ``starts[i+1] == ends[i]``.
    phones : list of str
        One inventory label per interval.
    source : str
        Where it came from (a file name, or a description), used in error messages.
    """

    starts: np.ndarray
    ends: np.ndarray
    phones: list
    source: str = "<memory>"
    lines: list = field(default=None, repr=False)

    def __post_init__(self):
        self.starts = np.asarray(self.starts, dtype=float)
        self.ends = np.asarray(self.ends, dtype=float)
        self.phones = list(self.phones)

    def __len__(self):
        return len(self.phones)

    @property
    def duration(self) -> float:
        """Length of the alignment in seconds (end of its last interval)."""
        return float(self.ends[-1]) if len(self) else 0.0

    def n_frames(self, fps: float) -> int:
        """Number of video frames the alignment covers at ``fps`` (rounded to nearest)."""
        return int(round(self.duration * fps))

    def sample(self, fps: float, n_frames: int | None = None) -> list:
        """One phone per video frame, by the frame-centre rule.

        Frame ``i`` shows the phone whose interval contains the time ``(i + 0.5) / fps``;
        centres beyond the last interval take the last phone.
        """
        if fps <= 0:
            raise ValueError(f"fps must be positive, got {fps}")
        if n_frames is None:
            n_frames = self.n_frames(fps)
        centres = (np.arange(n_frames) + 0.5) / fps
        idx = np.searchsorted(self.ends, centres, side="right")
        idx = np.clip(idx, 0, len(self) - 1)
        return [self.phones[i] for i in idx]

    @classmethod
    def from_frames(cls, labels, fps: float, source: str = "<frames>") -> "Alignment":
        """An alignment whose intervals are the runs of equal labels of a per-frame list."""
        labels = list(labels)
        if not labels:
            raise AlignmentError(f"{source}: no frames to build an alignment from")
        starts, ends, phones = [], [], []
        for i, lab in enumerate(labels):
            if phones and phones[-1] == lab:
                ends[-1] = (i + 1) / fps
            else:
                starts.append(i / fps)
                ends.append((i + 1) / fps)
                phones.append(lab)
        return cls(np.array(starts), np.array(ends), phones, source)

    # --- writers (used by tests, the TTS front end and ingest) -------------------------
    def to_csv(self) -> str:
        out = io.StringIO()
        out.write("start,end,phone\n")
        for s, e, p in zip(self.starts, self.ends, self.phones):
            out.write(f"{s:.6f},{e:.6f},{p}\n")
        return out.getvalue()

    def to_htk(self) -> str:
        return "".join(
            f"{int(round(s * HTK_UNITS_PER_SECOND))} {int(round(e * HTK_UNITS_PER_SECOND))} {p}\n"
            for s, e, p in zip(self.starts, self.ends, self.phones)
        )

    def to_textgrid(self, tier: str = "phones", short: bool = False) -> str:
        """Praat TextGrid text, long form by default, one interval tier."""
        return textgrid([(tier, self.starts, self.ends, self.phones)], short=short)


def textgrid(tiers, duration: float | None = None, short: bool = False) -> str:
    """Praat TextGrid text (long form by default) of one or more interval tiers.

    Parameters
    ----------
    tiers : sequence of (name, starts, ends, labels)
        Interval tiers in order, times in seconds. A tier's intervals must be in time order
        and must not overlap; gaps (and the time up to ``duration``) become intervals with an
        empty label, as Praat and the Montreal Forced Aligner write them.
    duration : float, optional
        End of the TextGrid (default: the latest interval end).
    short : bool
        Praat's short text form instead of the long one.

    Raises
    ------
    AlignmentError
        Intervals out of order, overlapping or reversed (naming the tier and interval).
    """
    filled = []
    x1 = max([float(e[-1]) for _, _, e, _ in tiers if len(e)] + [float(duration or 0.0)])
    for name, starts, ends, labels in tiers:
        rows, t = [], 0.0
        for k, (s0, e0, lab) in enumerate(zip(starts, ends, labels), 1):
            s0, e0 = float(s0), float(e0)
            if e0 <= s0 or s0 < t - TOLERANCE:
                raise AlignmentError(f"tier {name!r}, interval {k} ({lab!r}, {s0}..{e0} s): "
                                     "intervals must be in time order, not overlap, and last "
                                     "longer than zero")
            if s0 > t + TOLERANCE:
                rows.append((t, s0, ""))
            rows.append((max(s0, t) if rows else s0, e0, str(lab)))
            t = e0
        if not rows:
            rows.append((0.0, x1, ""))
        elif t < x1 - TOLERANCE:
            rows.append((t, x1, ""))
        rows[0] = (0.0,) + rows[0][1:]
        rows[-1] = rows[-1][:1] + (x1,) + rows[-1][2:]
        filled.append((name, rows))

    def q(text):
        return '"' + text.replace('"', '""') + '"'

    if short:
        out = ['File type = "ooTextFile"', 'Object class = "TextGrid"', "", "0", repr(x1),
               "<exists>", str(len(filled))]
        for name, rows in filled:
            out += ['"IntervalTier"', q(name), "0", repr(x1), str(len(rows))]
            for s0, e0, lab in rows:
                out += [repr(float(s0)), repr(float(e0)), q(lab)]
        return "\n".join(out) + "\n"
    out = ['File type = "ooTextFile"', 'Object class = "TextGrid"', "", "xmin = 0 ",
           f"xmax = {x1!r} ", "tiers? <exists> ", f"size = {len(filled)} ", "item []: "]
    for i, (name, rows) in enumerate(filled, 1):
        out += [f"    item [{i}]:", '        class = "IntervalTier" ', f"        name = {q(name)} ",
                "        xmin = 0 ", f"        xmax = {x1!r} ",
                f"        intervals: size = {len(rows)} "]
        for k, (s0, e0, lab) in enumerate(rows, 1):
            out += [f"        intervals [{k}]:", f"            xmin = {float(s0)!r} ",
                    f"            xmax = {float(e0)!r} ", f"            text = {q(lab)} "]
    return "\n".join(out) + "\n"


# --------------------------------------------------------------------------------------
# Validation shared by all readers
# --------------------------------------------------------------------------------------
def _build(rows, source, inventory, what="line"):
    """Turn ``(start, end, label, where)`` rows into a validated Alignment.

    ``where`` is the line number (or interval number) shown in error messages.
    """
    starts, ends, phones, lines = [], [], [], []
    for start, end, label, where in rows:
        loc = f"{source}, {what} {where}"
        if not (math.isfinite(start) and math.isfinite(end)):
            raise AlignmentError(f"{loc}: times must be finite numbers, got {start}..{end}")
        if start < -TOLERANCE or end < -TOLERANCE:
            raise AlignmentError(f"{loc}: negative time {start}..{end} (label {label!r})")
        if end < start - TOLERANCE:
            raise AlignmentError(
                f"{loc}: reversed interval, end {end} is before start {start} (label {label!r})"
            )
        if end - start <= TOLERANCE:
            warnings.warn(f"{loc}: zero-length interval {label!r} at {start} s dropped",
                          stacklevel=3)
            continue
        try:
            phone = normalise_label(label, inventory)
        except KeyError:
            raise AlignmentError(
                f"{loc}: unknown phone {label!r}; expected one of the inventory "
                f"({', '.join(inventory)}) or an aligner spelling of silence "
                "(sil, sp, spn, empty); see toolkit.data.phones for the mapping"
            ) from None
        if starts:
            prev_end = ends[-1]
            if start < prev_end - TOLERANCE:
                raise AlignmentError(
                    f"{loc}: interval {start}..{end} ({label!r}) overlaps the previous one, "
                    f"which ends at {prev_end}"
                )
            if start > prev_end + TOLERANCE:
                raise AlignmentError(
                    f"{loc}: gap from {prev_end} to {start} s before {label!r}; every moment "
                    "must be labelled (label pauses as 'sil' or 'sp')"
                )
            start = prev_end
        elif start > TOLERANCE:
            raise AlignmentError(
                f"{loc}: the first interval starts at {start} s, not 0; label the leading "
                "silence as 'sil'"
            )
        else:
            start = 0.0
        starts.append(start)
        ends.append(end)
        phones.append(phone)
        lines.append(where)
    if not phones:
        raise AlignmentError(f"{source}: no intervals")
    return Alignment(np.array(starts), np.array(ends), phones, str(source), lines)


# --------------------------------------------------------------------------------------
# CSV
# --------------------------------------------------------------------------------------
def read_csv(path, inventory=DEFAULT_INVENTORY) -> Alignment:
    """Read a ``start,end,phone`` CSV file (seconds; optional header)."""
    text = _read_text(path)
    rows = []
    header_seen = False
    for lineno, rec in enumerate(csv.reader(io.StringIO(text)), 1):
        if not rec or all(not c.strip() for c in rec) or rec[0].lstrip().startswith("#"):
            continue
        if len(rec) != 3:
            raise AlignmentError(
                f"{path}, line {lineno}: expected 3 columns start,end,phone, got {len(rec)}: "
                f"{','.join(rec)!r}"
            )
        try:
            start, end = float(rec[0]), float(rec[1])
        except ValueError:
            if not rows and not header_seen:
                header_seen = True  # a header line such as 'start,end,phone'
                continue
            raise AlignmentError(
                f"{path}, line {lineno}: start and end must be numbers (seconds), got "
                f"{rec[0]!r}, {rec[1]!r}"
            ) from None
        rows.append((start, end, rec[2], lineno))
    return _build(rows, path, inventory)


# --------------------------------------------------------------------------------------
# HTK
# --------------------------------------------------------------------------------------
def read_htk(path, inventory=DEFAULT_INVENTORY) -> Alignment:
    """Read an HTK label file: ``start end label [score ...]``, times in 100 ns units."""
    text = _read_text(path)
    rows = []
    for lineno, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        if line == "///":
            raise AlignmentError(
                f"{path}, line {lineno}: multi-level HTK label files are not supported; "
                "keep only the phone level"
            )
        parts = line.split()
        if len(parts) < 3:
            raise AlignmentError(
                f"{path}, line {lineno}: expected 'start end label' (100 ns units), got {line!r}"
            )
        try:
            start, end = int(parts[0]), int(parts[1])
        except ValueError:
            raise AlignmentError(
                f"{path}, line {lineno}: start and end must be integers in 100 ns units, got "
                f"{parts[0]!r} {parts[1]!r}"
            ) from None
        rows.append((start / HTK_UNITS_PER_SECOND, end / HTK_UNITS_PER_SECOND, parts[2], lineno))
    return _build(rows, path, inventory)


# --------------------------------------------------------------------------------------
# Praat TextGrid
# --------------------------------------------------------------------------------------
_KEY_VALUE = re.compile(r"^[A-Za-z][\w ?]*?\s*=\s*(.*)$")
_HEADER_ONLY = re.compile(r"^(item|intervals|points)\s*\[\d*\]\s*:?\s*$")
_TIERS_FLAG = re.compile(r"^tiers\?\s*(.*)$")
_SIZE_LINE = re.compile(r"^(intervals|points)\s*:\s*size\s*=\s*(\S+)")


def _tokens(text: str, path):
    """Yield ``(token, lineno)`` for every value of a TextGrid in long or short form.

    A token is a quoted string (returned with its quotes, ``""`` unescaped to ``"``), a
    number or a flag like ``<exists>``. Keys (``xmin =``) and headers (``item [1]:``) of the
    long form are skipped, so both forms give the same token stream.
    """
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        lineno = i + 1
        line = lines[i].strip()
        i += 1
        if not line or line.startswith("!"):
            continue
        if _HEADER_ONLY.match(line):
            continue
        m = _SIZE_LINE.match(line)
        if m:
            yield m.group(2), lineno
            continue
        m = _KEY_VALUE.match(line) or _TIERS_FLAG.match(line)
        value = m.group(1).strip() if m else line
        if value.startswith('"'):
            # A string may span lines; it ends at a quote not followed by another quote.
            buf = value
            while not _closed_string(buf):
                if i >= len(lines):
                    raise AlignmentError(f"{path}, line {lineno}: unterminated string")
                buf += "\n" + lines[i]
                i += 1
            end = _string_end(buf)
            yield buf[: end + 1], lineno
            continue
        for part in value.split():
            yield part, lineno


def _string_end(s: str) -> int:
    j = 1
    while j < len(s):
        if s[j] == '"':
            if j + 1 < len(s) and s[j + 1] == '"':
                j += 2
                continue
            return j
        j += 1
    return -1


def _closed_string(s: str) -> bool:
    return _string_end(s) != -1


def _unquote(tok: str) -> str:
    return tok[1:-1].replace('""', '"')


def read_textgrid(path, tier: str | None = None, inventory=DEFAULT_INVENTORY) -> Alignment:
    """Read the phone tier of a Praat TextGrid (long or short text form)."""
    text = _read_text(path)
    toks = list(_tokens(text, path))
    pos = 0

    def take(kind: str):
        nonlocal pos
        if pos >= len(toks):
            raise AlignmentError(f"{path}: file ends early, expected {kind}")
        tok, ln = toks[pos]
        pos += 1
        if kind == "string":
            if not tok.startswith('"'):
                raise AlignmentError(f"{path}, line {ln}: expected a quoted {kind}, got {tok!r}")
            return _unquote(tok), ln
        if kind == "number":
            try:
                return float(tok), ln
            except ValueError:
                raise AlignmentError(f"{path}, line {ln}: expected a number, got {tok!r}") from None
        return tok, ln

    ftype, ln = take("string")
    oclass, ln2 = take("string")
    if ftype != "ooTextFile" or oclass != "TextGrid":
        raise AlignmentError(
            f"{path}: not a Praat TextGrid text file (file type {ftype!r}, object class "
            f"{oclass!r}); expected 'ooTextFile' / 'TextGrid'"
        )
    take("number")
    take("number")
    flag, ln = take("flag")
    if flag != "<exists>":
        raise AlignmentError(f"{path}: the TextGrid has no tiers, so there is no phone tier")
    n_tiers = int(take("number")[0])
    tiers = {}
    order = []
    for _ in range(n_tiers):
        tclass, _ = take("string")
        name, tline = take("string")
        take("number")
        take("number")
        n, _ = take("number")
        items = []
        if tclass == "IntervalTier":
            for k in range(int(n)):
                x0, lnk = take("number")
                x1, _ = take("number")
                label, _ = take("string")
                items.append((x0, x1, label, k + 1))
        elif tclass == "TextTier":
            for _k in range(int(n)):
                take("number")
                take("string")
        else:
            raise AlignmentError(f"{path}, line {tline}: unknown tier class {tclass!r}")
        order.append((name, tclass))
        if tclass == "IntervalTier":
            tiers[name] = items
    names = [n for n, c in order if c == "IntervalTier"]
    if tier is not None:
        chosen = next((n for n in names if n == tier), None)
    else:
        chosen = next((n for n in names if n.lower() in ("phones", "phone")), None)
        if chosen is None and len(names) == 1:
            chosen = names[0]
    if chosen is None:
        want = repr(tier) if tier else "'phones'"
        raise AlignmentError(
            f"{path}: no interval tier named {want}; the file has tiers "
            f"{[n for n, _ in order]}. Pass the phone tier's name (tier=... / --tier)."
        )
    return _build(tiers[chosen], f"{path} (tier {chosen!r})", inventory, what="interval")


# --------------------------------------------------------------------------------------
def read_alignment(path, fmt: str | None = None, tier: str | None = None,
                   inventory=DEFAULT_INVENTORY) -> Alignment:
    """Read an alignment, choosing the reader by ``fmt`` or by the file's extension.

    ``.TextGrid`` -> TextGrid, ``.lab`` / ``.rec`` / ``.htk`` -> HTK, ``.csv`` -> CSV.
    """
    path = Path(path)
    if fmt is None:
        ext = path.suffix.lower()
        fmt = {".textgrid": "textgrid", ".lab": "htk", ".rec": "htk", ".htk": "htk",
               ".csv": "csv"}.get(ext)
        if fmt is None:
            raise AlignmentError(
                f"{path}: cannot tell the alignment format from the extension {ext!r}; "
                "use .TextGrid, .lab (HTK) or .csv, or name the format"
            )
    if fmt == "textgrid":
        return read_textgrid(path, tier=tier, inventory=inventory)
    if fmt == "htk":
        return read_htk(path, inventory=inventory)
    if fmt == "csv":
        return read_csv(path, inventory=inventory)
    raise AlignmentError(f"unknown alignment format {fmt!r}; expected textgrid, htk or csv")


def _read_text(path) -> str:
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise AlignmentError(f"{path}: cannot read the alignment file: {e.strerror}") from None
    if data.startswith((b"\xff\xfe", b"\xfe\xff")):
        return data.decode("utf-16")
    if data.startswith(b"\xef\xbb\xbf"):
        return data[3:].decode("utf-8")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return data.decode("latin-1")
