"""The small pieces the hearing modules share: the bounded audio history and the robot's own-voice intervals."""

from __future__ import annotations

import asyncio

import numpy as np

from robot_runtime import FakeClock, wait_for
from robot_runtime_plugins.hearing.history import AudioHistory
from robot_runtime_plugins.hearing.selfvoice import OwnVoice


def test_history_is_bounded_and_addressed_by_time() -> None:
    h = AudioHistory(max_s=1.0)
    for i in range(100):  # 2 s of 20 ms chunks, sample value = chunk index
        h.append(10.0 + i * 0.02, np.full((320, 2), i, np.int16))
    assert 0.98 <= h.end - h.start <= 1.02 and h.end == 12.0
    x = h.extract(11.5, 11.6)
    assert x.shape == (1600, 2) and x[0, 0] == 75 and x[-1, 0] == 79
    assert h.extract(5.0, 6.0).shape[0] == 0  # long gone


def test_history_until_waits_for_the_audio() -> None:
    async def scenario() -> None:
        clock = FakeClock()
        h = AudioHistory(max_s=5.0)
        waiter = asyncio.ensure_future(h.until(0.1))
        await asyncio.sleep(0)
        h.append(0.0, np.zeros((800, 1), np.int16))
        await asyncio.sleep(0)
        assert not waiter.done()
        h.append(0.05, np.zeros((800, 1), np.int16))
        await asyncio.wait_for(waiter, 1.0)
        driver = clock.auto()
        try:
            await wait_for(clock, h.until(9.0), 2.0)  # never comes: the clock timeout answers
        except TimeoutError:
            pass
        else:
            raise AssertionError("expected a timeout")
        finally:
            driver.cancel()

    asyncio.run(scenario())


def test_own_voice_intervals_with_tail() -> None:
    v = OwnVoice(tail_s=0.3)
    v.update(True, 2.0)
    assert v.active(5.0) and not v.active(1.9)  # still speaking
    v.update(False, 3.0)
    assert v.active(3.2) and not v.active(3.4)
    assert v.overlaps(1.0, 2.1) and not v.overlaps(0.0, 1.9) and not v.overlaps(3.4, 9.0)
