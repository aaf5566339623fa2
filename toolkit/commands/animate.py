"""`toolkit animate`: text (spoken by TTS, or recorded) to a talking-head video (MP4 with the
speech), optionally a PNG strip; with ``--stream``, live: a fragmented MP4 written while the
text is still being spoken."""

from toolkit.commands._common import add_params_argument

ORDER = 80


def register(sub):
    p = sub.add_parser("animate", help="text to a talking-head video (MP4 with the speech)",
                       description="Speak a text with espeak-ng, select mouth samples for "
                       "every video frame by unit selection over the whole database, render "
                       "them into the database's background face and write an MP4 (H.264 + "
                       "AAC). With --audio the text is said by that recording instead "
                       "(aligned with it by pocketsphinx: toolkit[align]). Without --db the "
                       "built-in synthetic speaker is used (generated once and cached).")
    p.add_argument("--text", required=True, help="what to say")
    p.add_argument("--out", required=True, help="video file to write (.mp4)")
    p.add_argument("--db", default=None,
                   help="mouth database (.h5); default: the built-in speaker (cached)")
    p.add_argument("--features", default="lle", help="feature space plugin (default lle)")
    p.add_argument("--selector", default="viterbi", help="selector plugin (default viterbi)")
    add_params_argument(p)
    p.add_argument("--strip", default=None,
                   help="also write a PNG strip of frames labelled with frame number and "
                   "phonetic context")
    p.add_argument("--export", metavar="FILE", default=None,
                   help="also write the selection frame by frame (time, phone, viseme, source "
                   "sequence and frame, mouth size, cost parts) to FILE.json or FILE.tsv")
    p.add_argument("--frames", metavar="DIR", default=None,
                   help="also write every rendered frame as DIR/frame_000000.png, ... (a new "
                   "or empty folder)")
    p.add_argument("--overwrite", action="store_true",
                   help="with --frames: use a folder that has files in it, replacing its "
                   "frames (frames beyond the new animation are removed, other files kept)")
    p.add_argument("--audio", default=None,
                   help="recorded speech of the text (WAV or any format FFmpeg reads), "
                   "animated instead of TTS and muxed into the video")
    p.add_argument("--voice", default="en-us", help="espeak-ng voice (default en-us)")
    p.add_argument("--rate", type=int, default=None, help="speaking rate, words per minute")
    p.add_argument("--stream", action="store_true",
                   help="stream: select and render frames while espeak-ng is still speaking "
                   "and write a fragmented MP4 that a player can show while it is being "
                   "written; prints the time to the first frame")
    p.add_argument("--lag", type=int, default=10, metavar="FRAMES",
                   help="with --stream: the most frames a frame may wait before the best "
                   "current path decides it (default 10; frames decided earlier are exact)")
    p.add_argument("--unrestricted", action="store_true",
                   help="with --stream: a frame forced by the lag does not restrict the search, "
                   "so every exact frame is the offline animation's (default: later frames "
                   "continue the forced one, a cheaper path)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run)


def run_stream(args):
    import json

    from toolkit.animate.streaming import animate_stream
    from toolkit.errors import ConfigError

    for flag, value in (("--audio", args.audio), ("--strip", args.strip),
                        ("--export", args.export), ("--frames", args.frames)):
        if value is not None:
            raise ConfigError(f"--stream cannot be combined with {flag}; leave out one of "
                              "them (the offline animation writes strips, exports and frames)")
    if args.lag < 0:
        raise ConfigError(f"--lag {args.lag}: give a number of frames >= 0")
    selector = "viterbi_stream" if args.selector == "viterbi" else args.selector
    s = animate_stream(args.text, args.out, db=args.db, features=args.features,
                       selector=selector, lag=args.lag, params=args.params, voice=args.voice,
                       rate=args.rate,
                       selector_params={"restrict": False} if args.unrestricted else None)
    if args.json:
        s = {k: v for k, v in s.items() if k not in ("indices", "reasons", "durations")}
        print(json.dumps(s, indent=2))
        return 0
    print(f"wrote {s['out']} live (fragmented MP4): {s['frames']} frames at {s['fps']:g} fps "
          f"({s['duration']:.2f} s, {s['video_codec']} + aac), {len(s['phones'])} phones")
    print(f"time to first frame {s['first_frame_seconds']:.3f} s; streamed in "
          f"{s['seconds']:.2f} s ({s['realtime_factor']:.1f}x real time); selector "
          f"{s['selector']} lag {s['lag']}: {s['exact_frames']} frames exact, "
          f"{s['forced']} forced by the lag, {s['offline_frames']} provably the offline "
          "animation's")
    return 0


def run(args):
    import json

    from toolkit.animate.pipeline import animate

    if args.stream:
        return run_stream(args)
    if args.unrestricted:
        from toolkit.errors import ConfigError

        raise ConfigError("--unrestricted applies to --stream only")

    s = animate(args.text, args.out, db=args.db, features=args.features,
                selector=args.selector, params=args.params, strip=args.strip,
                voice=args.voice, rate=args.rate, export=args.export, frames=args.frames,
                overwrite_frames=args.overwrite, audio=args.audio)
    if args.json:
        s = {k: v for k, v in s.items() if k not in ("indices", "frame_phones")}
        print(json.dumps(s, indent=2))
        return 0
    kind = "built-in synthetic speaker" if s["synthetic"] else "recorded speaker"
    sec = s["seconds"]
    print(f"wrote {s['out']}: {s['frames']} frames at {s['fps']:g} fps "
          f"({s['duration']:.2f} s, {s['video_codec']} + aac), {len(s['phones'])} phones "
          f"({'espeak-ng' if s['speech'] == 'tts' else 'aligned with ' + s['speech']}), "
          f"{kind} {s['database'] or ''}".rstrip())
    print(f"features {s['features']}, selector {s['selector']}; selection "
          f"{sec['selection']:.2f} s, rendering and encoding {sec['render_and_encode']:.2f} s "
          f"({s['realtime_factor']:.1f}x real time)")
    if s["strip"]:
        print(f"wrote {s['strip']} (frames {', '.join(map(str, s['strip_frames']))})")
    if s["frames_dir"]:
        stale = (f"; removed {s['stale_frames_removed']} frames left from a longer animation"
                 if s["stale_frames_removed"] else "")
        print(f"wrote {s['frames']} frames to {s['frames_dir']}/frame_000000.png .. "
              f"frame_{s['frames'] - 1:06d}.png{stale}")
    if s["export"]:
        print(f"wrote {s['export']} ({s['frames']} frames)")
    return 0
