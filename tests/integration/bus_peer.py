"""A separate client process for the bus integration tests (run as a script).

Usage: python bus_peer.py ENDPOINT MODE [ARG]
  publish N   publish N numbered payloads on uavfuse/t/r1/camera/c1/detections, then exit
  token       declare presence uavfuse/t/r1/camera/c1, subscribe and serve, wait for SIGTERM
  stream      declare presence, drain a ring-channel subscription (Bus.subscribe_stream) until SIGTERM
"""

import sys
import time

from common.bus import Bus, stop_event_on_signals
from common.config import BusSettings


def main() -> int:
    endpoint, mode = sys.argv[1], sys.argv[2]
    stop = stop_event_on_signals()
    settings = BusSettings(connect=[endpoint], connect_timeout_ms=3000)
    with Bus(settings) as bus:
        if mode == "publish":
            n = int(sys.argv[3])
            time.sleep(0.5)  # let the subscriber's interest reach us through the router
            for i in range(n):
                bus.put("uavfuse/t/r1/camera/c1/detections", i.to_bytes(4, "big"))
            time.sleep(0.5)
        elif mode == "token":
            bus.declare_presence("uavfuse/t/r1/camera/c1")
            bus.subscribe("uavfuse/t/**")
            bus.watch_presence("uavfuse/t/*/*/*")
            bus.serve("uavfuse/t/r1/camera/c1/status", lambda k, p: b"ok:" + p.encode())
            print("ready", flush=True)
            while not stop.wait(0.1):
                pass
        elif mode == "stream":
            bus.declare_presence("uavfuse/t/r1/camera/c1")
            stream = bus.subscribe_stream("uavfuse/t/**")
            print("ready", flush=True)
            while not stop.is_set():
                stream.drain_wait(0.05)
    return 0


if __name__ == "__main__":
    sys.exit(main())
