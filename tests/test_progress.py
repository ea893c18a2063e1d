"""Progress on stderr: plain lines with an ETA off a terminal, throttled, and ticks from jitted code."""
import io

import jax
import jax.numpy as jnp

from curiojax.infra import progress


def test_plain_lines_count_steps_and_give_an_eta():
    out = io.StringIO()
    with progress.task("data: train", 300, unit="pose", stream=out) as t:
        t.update(100, note="batch 1")
        t.skip(100)                 # found done: leaves the total
        t.update(100, note="batch 2")
    lines = out.getvalue().splitlines()
    assert len(lines) == 2 and out.getvalue().count("\r") == 0       # not a terminal: no bar
    assert lines[0].startswith("data: train: 100/300 poses (33%), batch 1, ") and "ETA" in lines[0]
    assert lines[1].startswith("data: train: 200/200 poses (100%), batch 2, ") and lines[1].endswith("ETA 0 s")


def test_lines_are_throttled_but_the_last_one_is_shown():
    out = io.StringIO()
    with progress.task("wander", 50, unit="step", stream=out, interval=3600) as t:
        for _ in range(50):
            t.update()
    lines = out.getvalue().splitlines()
    assert len(lines) == 2 and lines[0].startswith("wander: 1/50") and lines[1].startswith("wander: 50/50")


def test_ticks_from_a_vmapped_scan_count_every_room_and_step():
    def run(x):
        def body(c, t):
            progress.tick("w", c)     # c is batched over the rooms
            return c + x, None
        return jax.lax.scan(body, 0.0, jnp.arange(5))[0]

    rooms = jax.jit(jax.vmap(run))
    with progress.task("w", 15, stream=io.StringIO(), show=False) as t:
        jax.block_until_ready(rooms(jnp.arange(3.0)))
        jax.effects_barrier()
    assert t.done == 15
    rooms(jnp.arange(3.0))            # no task open: nothing to advance, no error
    jax.effects_barrier()
