"""A lossy relay between carriers: FleetState dropped and delayed in stages as the core comms model.

`FleetRelay` gives every (sender, stage) message the fate ``Comms.arrivals(carriers, N, seed)``
draws for it, the same drop sequence `evaluate --comms ... --seed S` uses: the message carrier a
sends after stage s reaches carrier b before b decides stage ``arrivals[s, a, b]`` (s + 1 + delay),
or never. `on_message` takes what a sender published (a repeat of a (sender, stage) already seen is
ignored: its fate is drawn once); `due(receiver, stage)` hands over, in the order sent, what the
receiver must have heard before deciding ``stage``; `expected(receiver, stage)` is the newest stage
it then holds from each teammate. Used by the ROS tests to run carriers as processes and get the
core's numbers.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from marsupial_deploy_ros.io.messages import FleetStateRecord
from marsupial_deploy_ros.planning.comms import NEVER, Comms


class FleetRelay:
    """Seeded drop/delay of FleetState between ``carriers`` over ``stages`` (module docstring)."""

    def __init__(self, comms: Comms, carriers: Sequence[str], stages: int, seed: int) -> None:
        self.carriers = tuple(str(c) for c in carriers)
        self.stages = int(stages)
        self.arrival = comms.arrivals(self.carriers, self.stages, int(seed))
        self._seen: set[tuple[str, int]] = set()
        self._held: list[tuple[int, int, FleetStateRecord]] = []  # (due, receiver, message)
        self.counters = {"received": 0, "repeats": 0, "dropped": 0, "held": 0, "delivered": 0}

    def on_message(self, record: FleetStateRecord) -> None:
        """A message a carrier published: drawn once per (sender, stage), held for its receivers."""
        key = (record.carrier_id, int(record.stage))
        if record.carrier_id not in self.carriers or not 0 <= key[1] < self.stages:
            return
        if key in self._seen:
            self.counters["repeats"] += 1
            return
        self._seen.add(key)
        self.counters["received"] += 1
        a = self.carriers.index(record.carrier_id)
        for b in range(len(self.carriers)):
            if b == a:
                continue
            due = int(self.arrival[key[1], a, b])
            if due == NEVER:
                self.counters["dropped"] += 1
            else:
                self.counters["held"] += 1
                self._held.append((due, b, record))

    def seen(self, sender: str, stage: int) -> bool:
        """True once the message ``sender`` sent after ``stage`` has reached the relay."""
        return (str(sender), int(stage)) in self._seen

    def due(self, receiver: str, stage: int) -> list[FleetStateRecord]:
        """The held messages ``receiver`` must hear before deciding ``stage`` (removed from the relay)."""
        b = self.carriers.index(receiver)
        out = [m for due, r, m in self._held if r == b and due <= stage]
        self._held = [(due, r, m) for due, r, m in self._held if not (r == b and due <= stage)]
        self.counters["delivered"] += len(out)
        return out

    def expected(self, receiver: str, stage: int) -> dict[str, int]:
        """{teammate: newest stage ``receiver`` holds from it when deciding ``stage``}: the messages
        sent after stages < ``stage`` that are due by then (teammates never heard from are absent)."""
        b = self.carriers.index(receiver)
        out: dict[str, int] = {}
        for a, cid in enumerate(self.carriers):
            if a == b:
                continue
            sent = np.flatnonzero(self.arrival[: max(0, stage), a, b] <= stage)
            if sent.size:
                out[cid] = int(sent.max())
        return out
