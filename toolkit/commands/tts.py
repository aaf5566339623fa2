"""`toolkit tts`: what the text-to-speech front end gives (phones with timings, audio)."""

ORDER = 70


def register(sub):
    p = sub.add_parser("tts", help="speak a text: phone alignment (CSV) and audio (WAV)",
                       description="Synthesise a text with espeak-ng and write its phones with "
                       "start and end times (CSV start,end,phone in seconds, inventory labels) "
                       "and the audio (16-bit mono WAV). The durations add up exactly to the "
                       "audio length.")
    p.add_argument("--text", required=True, help="what to say")
    p.add_argument("--out", default=None, help="phone alignment to write (.csv)")
    p.add_argument("--wav", default=None, help="audio to write (.wav)")
    p.add_argument("--voice", default="en-us", help="espeak-ng voice (default en-us)")
    p.add_argument("--rate", type=int, default=None,
                   help="speaking rate in words per minute (default espeak-ng's, 175)")
    p.set_defaults(func=run)


def run(args):
    from toolkit.animate.tts import synthesize, write_wav
    from toolkit.files import write_text_atomic

    r = synthesize(args.text, voice=args.voice, rate=args.rate)
    al = r.alignment()
    if args.out:
        write_text_atomic(args.out, al.to_csv())
    if args.wav:
        write_wav(args.wav, r.audio, r.sample_rate)
    if not args.out:
        print(al.to_csv(), end="")
    print(f"{len(r.phones)} phones, {r.duration:.3f} s of audio at {r.sample_rate} Hz"
          + (f"; wrote {args.out}" if args.out else "")
          + (f"; wrote {args.wav}" if args.wav else ""))
    return 0
