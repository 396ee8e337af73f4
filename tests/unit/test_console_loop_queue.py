"""The Zenoh -> asyncio hand-off (services/console/bridge.LoopQueue) and the page fan-out (hub.Hub)."""

from __future__ import annotations

import asyncio
import threading

from services.console.bridge import LoopQueue
from services.console.hub import RESYNC, Client, Hub


def test_items_pushed_from_other_threads_wake_the_loop_in_order_and_overflow_drops_the_oldest():
    async def main():
        q = LoopQueue(asyncio.get_running_loop(), capacity=100)
        tagged = q.tagged("alert")
        threads = [threading.Thread(target=lambda k=k: [tagged._push((k, i)) for i in range(30)]) for k in range(3)]
        for t in threads:
            t.start()
        got = []
        while len(got) + q.dropped < 90:
            got += await asyncio.wait_for(q.batch(), 2.0)
        for t in threads:
            t.join()
        assert q.dropped == 0 and all(tag == "alert" for tag, _ in got)
        for k in range(3):
            assert [i for tag, (kk, i) in got if kk == k] == list(range(30))  # per producer, in order
        for i in range(150):  # nobody draining: the newest 100 are kept
            q.push(i)
        assert q.dropped == 50 and await q.batch() == list(range(50, 150))

    asyncio.run(main())


def test_a_slow_page_loses_its_queue_and_gets_one_snapshot_instead():
    async def main():
        c = Client(ws=None, session=None, capacity=3)
        assert all(c.offer(f"m{i}") for i in range(3))
        assert not c.offer("m3")
        assert c.queue.qsize() == 1 and c.queue.get_nowait()[0] is RESYNC and c.resyncs == 1
        hub = Hub(lambda: {"type": "snapshot"}, capacity=2)
        hub.clients.add(c)
        for _ in range(4):  # the 4th finds the queue of 3 full
            hub.broadcast({"type": "tracks"})
        assert hub.resyncs == 1 and c.queue.qsize() == 1

    asyncio.run(main())
