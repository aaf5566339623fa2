"""`toolkit ingest`: add a recorded video and its phone alignment (or transcript) to a mouth
database."""

ORDER = 30


def register(sub):
    p = sub.add_parser(
        "ingest", help="build or extend a mouth database from a recorded video",
        description="Read a video of one speaker and its phone alignment (TextGrid, HTK .lab "
        "or CSV; or a transcript, aligned with the video's sound by pocketsphinx: "
        "toolkit[align]), estimate the head pose in every frame, cut normalised mouth images, "
        "keep the sound, measure "
        "mouth height and width, and write them to a mouth database (atomically: on any error "
        "an existing database is left untouched). Facial points come from a landmark source "
        "(--landmarks NAME, `toolkit plugins` lists them): dlib68 (dlib's 68-point predictor "
        "on every frame, needs pip install 'toolkit[landmarks]'; trained on iBUG 300-W, whose "
        "terms exclude commercial use), lbp (a built-in LBP face detector and head tracker), "
        "or a file another tool wrote (--landmarks FILE.csv: an OpenFace 2.0 "
        "FeatureExtraction CSV, or a CSV of named points: frame, left_eye_x, left_eye_y, "
        "right_eye_x, right_eye_y, optional nose_x, nose_y, mouth_left_x/_y, "
        "mouth_right_x/_y, mouth_top_x/_y, mouth_bottom_x/_y, confidence, success). The "
        "default is dlib68 when it is installed, else lbp. Frames where detection fails or "
        "confidence is low are reported and left out of the samples. Sources that give the "
        "lips (dlib68, OpenFace) also store the 20 mouth landmarks of every sample.")
    p.add_argument("--video", required=True, help="the recording (any format FFmpeg reads)")
    p.add_argument("--alignment", default=None,
                   help="phone alignment of the video (.TextGrid, .lab, .csv)")
    p.add_argument("--transcript", default=None,
                   help="what is said (UTF-8 text file); aligned with the sound when no "
                   "--alignment is given")
    p.add_argument("--audio", default=None,
                   help="the speech as its own file, as long as the video (default: the "
                   "video's sound track)")
    p.add_argument("--no-audio", action="store_true",
                   help="do not store the sound in the database")
    p.add_argument("--db", required=True, help="database file (.h5) to create or append to")
    p.add_argument("--landmarks", default=None, metavar="NAME|FILE.csv",
                   help="landmark source: dlib68, lbp, or a CSV (OpenFace 2.0 or named "
                   "points; NAME:FILE for another file reader); default dlib68 when installed, "
                   "else lbp")
    p.add_argument("--append", action="store_true",
                   help="add the video as a new sequence of an existing database")
    p.add_argument("--size", type=int, default=64,
                   help="mouth image size in pixels (default 64)")
    p.add_argument("--tier", default=None,
                   help="TextGrid tier with the phones (default: 'phones' or the only one)")
    p.add_argument("--min-confidence", type=float, default=None,
                   help="landmark frames below this confidence are dropped (default 0.75)")
    p.add_argument("--smooth", type=float, default=1.0,
                   help="head-pose smoothing, Gaussian sigma in frames (default 1; 0 = off)")
    p.add_argument("--iod-fraction", type=float, default=None,
                   help="inter-ocular distance in the mouth image, as a fraction of --size "
                   "(default 0.7: a crop 1.43 eye distances wide)")
    p.add_argument("--text", default="", help="what is said in the video (stored with it)")
    p.add_argument("--no-background", action="store_true",
                   help="do not store the full frames for rendering")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run)


def run(args):
    import json

    from toolkit.ingest.pipeline import ingest
    from toolkit.ingest.points import MIN_CONFIDENCE
    from toolkit.ingest.pose import IOD_FRACTION

    s = ingest(args.video, args.alignment, args.db, landmarks=args.landmarks,
               transcript=args.transcript, audio=args.audio, keep_audio=not args.no_audio,
               append=args.append, size=args.size, tier=args.tier,
               min_confidence=MIN_CONFIDENCE if args.min_confidence is None
               else args.min_confidence,
               smooth=args.smooth, background=not args.no_background, text=args.text,
               iod_fraction=IOD_FRACTION if args.iod_fraction is None else args.iod_fraction)
    if args.json:
        print(json.dumps(s, indent=2))
        return 0
    print(f"{'appended to' if args.append else 'wrote'} {s['db']}: sequence {s['sequence']!r} "
          f"(os {s['os']}), {s['samples']} of {s['frames']} frames as mouth samples at "
          f"{s['fps']:g} fps; the database now has {s['database_samples']} samples in "
          f"{s['database_sequences']} sequences")
    how = " (the default)" if s["landmark_default"] else ""
    kept = "; mouth landmarks stored" if s["mouth_landmarks"] else ""
    print(f"points     {s['landmark_source']}{how}{kept}; geometry from "
          f"{s['geometry_source']}")
    if s["landmark_notice"]:
        print(f"note       {s['landmark_notice']}")
    print(f"durations  video {s['video_duration']:.3f} s, alignment "
          f"{s['alignment_duration']:.3f} s"
          + (f" (aligned here: {s['aligned_words']} words)"
             if s["alignment_source"] == "aligned" else ""))
    if s["audio_source"] is None:
        print("sound      none (the video has no sound track)")
    else:
        src = s["audio_source"] if isinstance(s["audio_source"], str) \
            else s["audio_source"]["name"]
        print(f"sound      {src}, {s['audio_rate']} Hz, "
              + ("stored" if s["audio_stored"] else "not stored (--no-audio)"))
    if s["failed_frames"]:
        few = ", ".join(str(i) for i in s["failed"][:12])
        more = ", ..." if s["failed_frames"] > 12 else ""
        print(f"dropped    {s['failed_frames']} frames (not samples): {few}{more}")
        for why, k in sorted(s["failure_reasons"].items(), key=lambda kv: -kv[1]):
            print(f"           {k:>5} x {why}")
    else:
        print("dropped    no frames")
    print(f"background {s['background_frames']} frames stored")
    for w in s["warnings"]:
        print(f"warning: {w}")
    return 0
