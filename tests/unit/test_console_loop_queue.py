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


class _Bus:
    """Records the inboxes the bridge subscribes with (no Zenoh: the hand-off is pure logic)."""

    def __init__(self):
        self.inboxes = {}

    def subscribe(self, key_expr, inbox=None):
        self.inboxes[key_expr] = inbox

    def watch_presence(self, key_expr, inbox=None):
        self.inboxes[key_expr] = inbox

    def routers(self):
        return []


def test_a_burst_of_snapshots_keeps_the_newest_per_camera_and_never_displaces_alerts():
    from common import keys
    from common.bus import Received
    from services.console.bridge import Bridge
    from services.console.state import ConsoleState

    async def main():
        bus = _Bus()
        bridge = Bridge(bus, "demo", [], ConsoleState(crops=object()), hub=None)
        bridge.start(asyncio.get_running_loop())
        try:
            q = bridge.queue
            alerts = bus.inboxes[keys.fusion("demo", "alerts")]
            snaps = bus.inboxes[keys.all_snapshots("demo")]
            cams = [keys.snapshot("demo", "west", "west-cam1"), keys.snapshot("demo", "east", "east-cam1")]
            for i in range(q.capacity + 1000):  # more snapshots than the deque holds, alerts among them
                snaps._push(Received(cams[i % 2], b"snap%d" % i, i))
                if i % 500 == 0:
                    alerts._push(Received("alert", b"alert%d" % i, i))
            got = await asyncio.wait_for(q.batch(), 2.0)
        finally:
            bridge.stop()
        n = q.capacity + 1000
        assert [it.payload for tag, it in got if tag == "alert"] == [b"alert%d" % i for i in range(0, n, 500)]
        assert sorted(it.payload for tag, it in got if tag == "snapshot") == sorted([b"snap%d" % (n - 1),
                                                                                    b"snap%d" % (n - 2)])
        assert q.dropped == 0 and q.replaced == n - 2

    asyncio.run(main())


def test_slots_are_bounded_and_a_slot_put_wakes_the_loop():
    async def main():
        q = LoopQueue(asyncio.get_running_loop(), capacity=10, max_slots=2)
        waiting = asyncio.ensure_future(q.batch())
        await asyncio.sleep(0.05)  # the loop waits on an empty queue
        threading.Thread(target=q.put_latest, args=("a", 1)).start()
        assert await asyncio.wait_for(waiting, 2.0) == [1]
        for k in "abca":
            q.put_latest(k, k)
        assert await q.batch() == ["a", "b"] and q.slots_full == 1 and q.replaced == 1

    asyncio.run(main())
