"""A plugin for the CLI tests, loaded by dotted path: writes the sequence number of every audio chunk it receives."""

from dataclasses import dataclass

from robot_runtime import Module, hookimpl, setting
from robot_runtime.topics import AUDIO, AudioChunk


@dataclass(frozen=True)
class SinkConfig:
    path: str = setting("", help="file to append received sequence numbers to")
    delay_s: float = setting(0.0, min=0.0, help="clock time each message takes to handle")


class Sink(Module):
    name = "sink"
    Config = SinkConfig
    subscribes = (AUDIO,)

    async def start(self) -> None:
        self.out = open(self.config.path, "a", buffering=1)
        self.ctx.subscribe(AUDIO, self.on_audio)

    async def on_audio(self, msg: AudioChunk) -> None:
        if self.config.delay_s:
            await self.ctx.clock.sleep(self.config.delay_s)
        self.out.write(f"{msg.seq}\n")

    async def stop(self) -> None:
        self.out.close()


@hookimpl
def robot_runtime_modules() -> list[type[Module]]:
    return [Sink]
