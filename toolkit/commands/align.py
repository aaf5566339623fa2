"""`toolkit align`: the words and phones of a transcript in time, from its recording."""

ORDER = 25


def register(sub):
    p = sub.add_parser(
        "align", help="forced alignment: a transcript's words and phones in its recording",
        description="Align what is said (--text or --text-file) with its recording (--audio, "
        "or the sound track of --video) offline with pocketsphinx and its bundled US English "
        "model (install toolkit[align]), and write a Praat TextGrid with 'words' and "
        "'phones' tiers (phones in the toolkit's inventory), which `toolkit ingest "
        "--alignment` and Praat read; .csv or .lab writes the phones only. Words the "
        "dictionary lacks get espeak-ng's pronunciation. A transcript that does not match "
        "the speech, or audio without speech, is an error.")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--audio", help="the recording (WAV, FLAC, MP3, ...)")
    src.add_argument("--video", help="a video whose sound track is aligned (time 0 = its "
                     "first frame)")
    txt = p.add_mutually_exclusive_group(required=True)
    txt.add_argument("--text", help="what is said")
    txt.add_argument("--text-file", help="what is said, in a UTF-8 text file")
    p.add_argument("--out", required=True,
                   help="alignment to write: .TextGrid (words and phones), .csv or .lab")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run)


def run(args):
    import json
    from pathlib import Path

    from toolkit.errors import ToolkitError
    from toolkit.files import read_text, write_text_atomic
    from toolkit.speech.align import align
    from toolkit.video import read_audio

    out = Path(args.out)
    fmt = out.suffix.lower()
    if fmt not in (".textgrid", ".csv", ".lab"):
        raise ToolkitError(f"--out {out}: write a .TextGrid (words and phones), .csv or .lab "
                           "(phones) file")
    text = args.text if args.text is not None else read_text(args.text_file, "transcript")
    source = args.audio or args.video
    samples, rate = read_audio(source)
    r = align(samples, rate, text, where=source)
    body = {".textgrid": r.to_textgrid, ".csv": r.phones.to_csv,
            ".lab": r.phones.to_htk}[fmt]()
    write_text_atomic(out, body)
    summary = {"out": str(out), "source": source, "duration": r.duration,
               "words": len(r.words), "phones": len(r.phones), "mean_fit": r.mean_fit,
               "worst_fit": r.worst_fit, "worst_at": list(r.worst_at),
               "letter_to_sound": r.letter_to_sound, **r.info}
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    print(f"wrote {out}: {len(r.words)} words, {len(r.phones)} phone intervals over "
          f"{r.duration:.2f} s of {source} ({r.info['aligner']} {r.info['version']})")
    print(f"fit        {r.mean_fit:.1f} per frame on average, worst {r.worst_fit:.1f} at "
          f"{r.worst_at[0]:.2f}-{r.worst_at[1]:.2f} s (0 is a perfect fit)")
    for w, ph in r.letter_to_sound.items():
        print(f"guessed    {w!r} as {' '.join(ph)} (not in the dictionary; espeak-ng)")
    return 0
