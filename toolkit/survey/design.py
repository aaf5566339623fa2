"""Survey designs: the stimuli, the questions, and which stimuli each rater sees in which order.

Three designs (:data:`DESIGNS`):

- ``turing``: one clip per stimulus, recorded or synthetic?
- ``ab``: two clips of the same sentence (A, then B), which is more natural (and, when the
  clips have sound, which is better in sync), or no difference;
- ``mos``: one clip, naturalness (and lip sync, with sound) on the 1-5 absolute category
  rating scale of ITU-T P.800.

Every design is complete and balanced: each rater sees every sentence once in every
condition (``ab``: once in every pair of conditions, the pair shown A-B to half the raters
and B-A to the other half), in an order shuffled per rater from the survey's seed, with the
same sentence twice in a row avoided where possible. A few attention checks with a known
right answer are mixed in at random places (never first): a broken clip (the recording's
frames shuffled in time), and for ``ab`` also an identical pair.

Everything here is pure: sentences and conditions in, the design part of the manifest out;
:mod:`toolkit.survey.make` renders the clips.
"""

from __future__ import annotations

import itertools

import numpy as np

from toolkit.errors import ToolkitError

DESIGNS = ("turing", "ab", "mos")
#: The condition name of the recorded clips.
RECORDED = "recorded"

_MOS_LABELS = ["1 Bad", "2 Poor", "3 Fair", "4 Good", "5 Excellent"]
_AB_CHOICES = [[0, "A"], [1, "B"], [2, "No difference"]]

INSTRUCTIONS = {
    "turing": "Each clip shows a speaking mouth. Some clips are recordings; the others were "
              "put together by a computer from pieces of recordings. Watch each clip to the "
              "end, then say which you think it is.",
    "ab": "Each page shows two clips, A and B, of the same sentence. Watch both to the end, "
          "then say which one looks more natural, or that you see no difference.",
    "mos": "Watch each clip to the end, then rate it.",
}


def questions(design: str, audio: bool) -> list[dict]:
    """The questions of a design; the lip-sync question only when the clips have sound.

    Returns
    -------
    list of dict
        ``key``, ``text`` and ``choices`` (a list of ``[value, label]``).
    """
    if design == "turing":
        return [{"key": "real", "text": "Is this a recording, or computer-made?",
                 "choices": [[1, "Recording"], [0, "Computer-made"]]}]
    if design == "ab":
        qs = [{"key": "natural", "text": "Which clip looks more natural?",
               "choices": _AB_CHOICES}]
        if audio:
            qs.append({"key": "sync", "text": "In which clip do the lips match the speech "
                       "better?", "choices": _AB_CHOICES})
        return qs
    if design == "mos":
        scale = [[i + 1, lab] for i, lab in enumerate(_MOS_LABELS)]
        qs = [{"key": "natural", "text": "How natural does the mouth look?", "choices": scale}]
        if audio:
            qs.append({"key": "sync", "text": "How well do the lips match the speech?",
                       "choices": scale})
        return qs
    raise ToolkitError(f"unknown survey design {design!r}; choose one of {', '.join(DESIGNS)}")


def _broken_expected(design: str, qs: list[dict], recorded_pos: int | None = None) -> dict:
    """The answers an attentive rater gives to a broken clip (or a pair with one)."""
    if design == "turing":
        return {"real": [0]}
    if design == "mos":
        return {q["key"]: [1, 2] for q in qs}
    return {q["key"]: [recorded_pos] for q in qs}


def _order(items: list, sentence_of: dict, rng) -> list:
    """A shuffle of ``items`` with as few same-sentence neighbours as a few tries find."""
    best, best_bad = None, None
    for _ in range(50):
        perm = [items[i] for i in rng.permutation(len(items))]
        bad = sum(sentence_of[a] == sentence_of[b] for a, b in zip(perm, perm[1:]))
        if best is None or bad < best_bad:
            best, best_bad = perm, bad
        if bad == 0:
            break
    return best


def build_design(design: str, sentences: list[str], conditions: list[str], *, raters: int,
                 checks: int = 2, seed: int = 0, audio: bool = False,
                 clip_seconds: dict | None = None) -> dict:
    """The clips to render, the stimuli and every rater's ordered list.

    Parameters
    ----------
    design : {"turing", "ab", "mos"}
    sentences : list of str
        Sentence (test sequence) names.
    conditions : list of str
        :data:`RECORDED` first, then the combinations (``features/selector``).
    raters : int
        Number of rater lists.
    checks : int
        Attention checks per rater.
    seed : int
    audio : bool
        Whether the clips have sound (adds the lip-sync question to ``ab`` and ``mos``).
    clip_seconds : dict, optional
        Duration of each sentence's clips, by sentence name (stored with every clip).

    Returns
    -------
    dict
        ``questions``, ``clips`` (id -> sentence, condition, broken), ``stimuli`` (id ->
        clips, sentence, conditions, check, expected) and ``raters`` (id -> stimulus ids).
    """
    qs = questions(design, audio)
    if raters < 1:
        raise ToolkitError(f"a survey needs at least one rater, got --raters {raters}")
    if checks < 0:
        raise ToolkitError(f"--checks must be 0 or more, got {checks}")
    if not sentences:
        raise ToolkitError("a survey needs at least one sentence")
    if RECORDED not in conditions:
        raise ToolkitError(f"the conditions must include {RECORDED!r}")
    if design == "ab" and len(conditions) < 2:
        raise ToolkitError("an ab survey needs at least two conditions")
    if len(set(conditions)) != len(conditions) or len(set(sentences)) != len(sentences):
        raise ToolkitError("sentence and condition names must be unique")
    rng = np.random.default_rng(seed)
    secs = clip_seconds or {}

    # clips: every sentence in every condition, and a broken recording of each sentence;
    # ids in a shuffled order, so that a clip's name says nothing about its condition
    specs = [(s, c, False) for s in sentences for c in conditions]
    if checks:
        specs += [(s, RECORDED, True) for s in sentences]
    clips, clip_of = {}, {}
    for k, i in enumerate(rng.permutation(len(specs))):
        s, c, broken = specs[i]
        cid = f"c{k:03d}"
        clips[cid] = {"sentence": s, "condition": c, "broken": broken,
                      "seconds": float(secs.get(s, 0.0))}
        clip_of[(s, c, broken)] = cid

    # main stimuli
    main = []  # (sentence, clip conditions) in canonical order
    if design == "ab":
        pairs = list(itertools.combinations(conditions, 2))
        for s in sentences:
            for a, b in pairs:
                main.append((s, (a, b)))
                main.append((s, (b, a)))
    else:
        main = [(s, (c,)) for s in sentences for c in conditions]
    # check stimuli: broken clips, and for ab broken pairs and identical pairs
    check_specs = []
    others = [c for c in conditions if c != RECORDED]
    if checks:
        for s in sentences:
            if design == "ab":
                check_specs.append((s, "broken", ((s, RECORDED, False), (s, RECORDED, True))))
                check_specs.append((s, "broken", ((s, RECORDED, True), (s, RECORDED, False))))
                other = others[sentences.index(s) % len(others)]
                check_specs.append((s, "identical", ((s, other, False), (s, other, False))))
            else:
                check_specs.append((s, "broken", ((s, RECORDED, True),)))

    all_specs = [("main", s, tuple((s, c, False) for c in conds)) for s, conds in main]
    all_specs += [("check", s, (kind, cl)) for s, kind, cl in check_specs]
    stimuli, ids = {}, {}
    for k, i in enumerate(rng.permutation(len(all_specs))):
        role, s, spec = all_specs[i]
        sid = f"t{k:03d}"
        ids[i] = sid
        if role == "main":
            cl = [clip_of[x] for x in spec]
            stimuli[sid] = {"clips": cl, "sentence": s,
                            "conditions": [clips[c]["condition"] for c in cl],
                            "check": None, "expected": None}
        else:
            kind, cl_specs = spec
            cl = [clip_of[x] for x in cl_specs]
            if kind == "identical":
                expected = {q["key"]: [2] for q in qs}
            else:
                rec = [j for j, x in enumerate(cl_specs) if not x[2]]
                expected = _broken_expected(design, qs, rec[0] if rec else None)
            stimuli[sid] = {"clips": cl, "sentence": s,
                            "conditions": [clips[c]["condition"] for c in cl],
                            "check": kind, "expected": expected}

    # rater lists
    main_ids = {i: ids[i] for i, spec in enumerate(all_specs) if spec[0] == "main"}
    check_ids = [ids[i] for i, spec in enumerate(all_specs) if spec[0] == "check"]
    check_ids.sort()
    n_pairs = len(main) // 2 if design == "ab" else 0
    sentence_of = {sid: st["sentence"] for sid, st in stimuli.items()}
    lists = {}
    width = len(str(raters))
    for r in range(raters):
        rrng = np.random.default_rng([seed, r])
        if design == "ab":
            # pair p is shown in order (a, b) to raters with (r + p) even, else as (b, a)
            items = [main_ids[2 * p + (r + p) % 2] for p in range(n_pairs)]
        else:
            items = list(main_ids.values())
        items = _order(items, sentence_of, rrng)
        if check_ids and checks:
            # each rater gets `checks` different checks (at most the pool), rotating over it
            k = min(checks, len(check_ids))
            start = (r * k) % len(check_ids)
            chosen = [check_ids[(start + j) % len(check_ids)] for j in range(k)]
            for cid in chosen:
                pos = int(rrng.integers(1, len(items) + 1)) if items else 0
                items.insert(pos, cid)
        lists[f"r{r + 1:0{width}d}"] = items
    # keep what some rater sees
    used = {sid for items in lists.values() for sid in items}
    stimuli = {sid: st for sid, st in stimuli.items() if sid in used}
    used_clips = {c for st in stimuli.values() for c in st["clips"]}
    clips = {cid: c for cid, c in clips.items() if cid in used_clips}
    return {"questions": qs, "clips": clips, "stimuli": stimuli, "raters": lists}
