"""The closed loop of N stacks on the batched engine, written once for the evaluation, the benchmarks'
continuing trials and the trainer: per frame the worlds' view (BatchedWorld.observe), the oracle's detections,
the control side (BatchControl: tracker, controllers, mux), the worlds stepped with its commands; on a loss
beyond recovery ``on_lost="reset"`` restarts that env's scenario with its restart seed (the bus launcher's
``--on-lost reset``), ``"continue"`` leaves it to the caller (a trial that ends at its first loss)."""
from __future__ import annotations

import numpy as np

from research.engine.control import BatchControl
from research.engine.twin import BatchedWorld

ON_LOST = ("reset", "continue")


def padded(dets) -> np.ndarray:
    """Per-env detection lists as (N, D, 5) rows, NaN past each env's detections (BatchControl's input)."""
    out = np.full((len(dets), max(1, max((len(d) for d in dets), default=0)), 5), np.nan)
    for i, d in enumerate(dets):
        if d:
            out[i, :len(d)] = d
    return out


class ClosedLoop:
    """``world`` and ``control`` stepped together, one frame per ``step()``, which returns that frame's view
    (the world as the camera saw it, before the step) and the control side's output."""

    def __init__(self, world: BatchedWorld, control: BatchControl, on_lost: str = "reset"):
        if on_lost not in ON_LOST:
            raise ValueError(f"on_lost {on_lost!r}; valid: {', '.join(ON_LOST)}")
        self.world, self.control, self.on_lost = world, control, on_lost

    def step(self):
        obs, perception = self.perceive()
        return obs, self.act(perception)

    def perceive(self):
        """A frame's first half: the view, the detections and what the controllers make of them
        (BatchControl.perceive); returns (view, perception)."""
        world = self.world
        obs = world.observe()
        return obs, self.control.perceive(padded(world.detect(obs.view)), world.utime, -obs.position_m[:, 2])

    def act(self, perception, external=None):
        """The frame's second half: the decision (the DQN's policy, or ``external`` actions: BatchDqn.choose),
        the worlds stepped with its commands, the lost-target rule."""
        world = self.world
        out = self.control.decide(perception, external)
        n = len(out.speed)
        world.step(np.column_stack([out.speed, np.zeros(n), out.pitch, out.yaw, out.heave]))
        if self.on_lost == "reset" and out.lost_now.any():
            rows = np.flatnonzero(out.lost_now)
            world.reset(out.reset_seeds[rows], rows)
        return out
