"""The card emulator's idle catch-up: with every slider killed nothing evolves but the encoder
noise, so a day of servo cycles (195 million at 2.2588 kHz) is caught up in one step.

The default run checks that the skip happens (``tests/test_emulator.py``: the noise generator
of a card caught up over 10^4 cycles is that of a card that ran one); this bench holds its
cost: median <= 50 ms for the day (one plant step is microseconds; without the skip the day
would take minutes).
"""

from __future__ import annotations

IDLE_DAY_MEDIAN_MAX_S = 0.05


def test_idle_catch_up_of_a_day(benchmark):
    from rtctl.config.loader import config_from_dict
    from sim_hal.emulator_card import Card
    cfg = config_from_dict({"plant": {"gravity": 0.0}})
    now = [10**9]

    def setup():
        card = Card(cfg, lambda: now[0])
        now[0] += int(86400e9)
        return (card,), {}

    benchmark.pedantic(lambda card: card.advance(), setup=setup, rounds=20, warmup_rounds=1)
    assert benchmark.stats.stats.median <= IDLE_DAY_MEDIAN_MAX_S
