"""The ``vad`` module: sound detection on the microphone stream.

Every 20 ms frame of ``audio.chunk`` goes through the :class:`~.segmenter.Segmenter`; its per-frame flag is published
on ``vad.flag`` (for the dashboard), and utterance onsets and ends on ``utterance.started`` / ``utterance.ended``.
All times are taken from the chunks' own timeline, so a file replayed on a fake clock gives the same utterances as
in real time. While ``voice.state`` says the robot is speaking, its voice does not start or extend an utterance.
"""

from __future__ import annotations

from dataclasses import dataclass

from robot_runtime import Module, setting
from robot_runtime import topics as T

from .framing import VAD_RATES, Framer
from .segmenter import Ended, Segmenter, SegmenterSettings, Started
from .selfvoice import OwnVoice


@dataclass(frozen=True)
class VadConfig(SegmenterSettings):
    frame_ms: int = setting(20, choices=(10, 20, 30), help="webrtcvad frame length; the paper triggers every 20 ms")
    own_voice_tail_s: float = setting(0.3, min=0.0, max=5.0, help="after the robot stops speaking, still ignore sound")


class VadModule(Module):
    name = "vad"
    Config = VadConfig
    publishes = (T.VAD, T.UTTERANCE_STARTED, T.UTTERANCE_ENDED)
    subscribes = (T.AUDIO, T.VOICE_STATE, T.SOURCE_ENDED)

    async def start(self) -> None:
        c: VadConfig = self.config
        self.own_voice = OwnVoice(c.own_voice_tail_s)
        self.framer: Framer | None = None
        self.segmenter: Segmenter | None = None
        self.utterance_id = 0
        self._bad_rate_logged = False
        self._audio = self.ctx.subscribe(T.AUDIO, self.on_audio)
        self.ctx.subscribe(T.VOICE_STATE, self.on_voice)
        self.ctx.subscribe(T.SOURCE_ENDED, self.on_source_ended)

    def _setup(self, rate: int) -> bool:
        """(Re)build the framer and segmenter for the stream's rate; False if webrtcvad cannot take it."""
        if self.framer is not None and self.framer.rate == rate:
            return True
        if rate not in VAD_RATES:
            if not self._bad_rate_logged:
                self.ctx.log.error("vad_unsupported_rate", rate=rate, supported=list(VAD_RATES))
                self._bad_rate_logged = True
            return False
        c: VadConfig = self.config
        self.framer = Framer(rate, c.frame_ms)  # frame_ms is one of webrtcvad's, the config checks that
        self.segmenter = Segmenter(c, rate, c.frame_ms)
        return True

    async def on_voice(self, msg: T.VoiceState) -> None:
        self.own_voice.update(msg.speaking, msg.t)

    async def on_audio(self, chunk: T.AudioChunk) -> None:
        if not self._setup(chunk.rate):
            return
        assert self.framer is not None and self.segmenter is not None
        for t, frame in self.framer.push(chunk.start, chunk.samples):
            step = self.segmenter.feed(t, frame, own_voice=self.own_voice.active(t))
            f = step.flag
            flag = T.VadFlag(frame_time=f.time, speech=f.speech, energy_db=round(f.energy_db, 1))
            await self.ctx.publish(T.VAD, flag)
            if isinstance(step.event, Started):
                self.utterance_id += 1
                self.ctx.log.info("utterance_started", utterance_id=self.utterance_id, onset=round(step.event.onset, 3))
                await self.ctx.publish(T.UTTERANCE_STARTED, T.UtteranceStarted(self.utterance_id, step.event.onset))
            elif isinstance(step.event, Ended):
                await self._ended(step.event)

    async def _ended(self, e: Ended) -> None:
        self.ctx.log.info("utterance_ended", utterance_id=self.utterance_id, onset=round(e.onset, 3),
                          end=round(e.end, 3))
        await self.ctx.publish(T.UTTERANCE_ENDED, T.UtteranceEnded(self.utterance_id, e.onset, e.end))

    async def on_source_ended(self, msg: T.SourceEnded) -> None:
        """End of input: let the queued audio through first, then close the open utterance."""
        while self._audio.depth or self._audio.busy:
            await self.ctx.clock.sleep(0)
        if self.segmenter is not None and (e := self.segmenter.flush()) is not None:
            await self._ended(e)
