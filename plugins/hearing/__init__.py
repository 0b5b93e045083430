"""Hearing: sound detection (webrtcvad + a dynamic energy threshold), sound direction (GCC-PHAT) and speech-to-text.

The signal processing lives in small clock-free classes (:mod:`.framing`, :mod:`.segmenter`, :mod:`.direction`) so it
can be tested and benchmarked on files; the modules in :mod:`.vad`, :mod:`.direction` and :mod:`.stt` wrap them for the
bus, and :mod:`.plugin` registers everything.
"""
