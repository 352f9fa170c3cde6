"""A node on an in-memory bus, driven from the test thread: no router, no process, no
thread. Delivery on the memory bus is synchronous, so after :meth:`Harness.feed` everything
the node published is already in the probe's inbox: nothing needs waiting for."""

from __future__ import annotations

import msgspec

from mazebot.common import topics as T
from mazebot.common.membus import MemoryBus, MemoryRouter
from mazebot.common.node import Node, ServiceCore

NS = "test"


class Harness:
    """A node on a memory bus, driven from the test thread: put inputs, drain the node,
    read what it published (delivery is synchronous, so nothing needs waiting for)."""

    def __init__(self, service: ServiceCore, *, lockstep: bool = True,
                 router: MemoryRouter | None = None) -> None:
        self.router = router or MemoryRouter()
        self.probe = MemoryBus(self.router, "pytest", namespace=NS)
        self.probe.subscribe_many((*service.spec.outputs, T.EVENTS))
        self.pubs = {t.type: self.probe.publisher(t) for t in service.spec.inputs}
        self.node = Node(service, MemoryBus(self.router, service.spec.name, namespace=NS),
                         lockstep=lockstep, announce=False)
        self.node.start()

    def feed(self, *msgs: msgspec.Struct) -> list[msgspec.Struct]:
        for m in msgs:
            self.pubs[type(m)].put(m)
        self.node.drain()
        out = []
        while not self.probe.inbox.empty():
            out.append(self.probe.inbox.get_nowait()[1])
        return out
