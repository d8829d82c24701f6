"""Cost of SocketcandServer.broadcast from a thread that is not the server's (the
real-time bench's case), against encode_frame alone (the baseline, same run), and the
round trip time of a frame through python-can's socketcand client. Medians; no pass/fail.

    python scripts/benchmarks/socketcand.py
"""

from __future__ import annotations

import logging
import queue
import statistics
import threading
import time

import can

from sim_backend.socketcand import encode_frame, run_in_thread

# python-can's client logs a warning each time a TCP read ends inside a message (bursts
# over 1024 bytes); that is its chatter, not an error.
logging.getLogger("can.interfaces.socketcand").setLevel(logging.ERROR)

FRAMES = 5_000
REPEATS = 5
ROUND_TRIPS = 500
BURST = 6


def main() -> None:
    frame = can.Message(timestamp=time.time(), arbitration_id=0x181, data=bytes(8), is_extended_id=False)
    replies: queue.Queue[can.Message] = queue.Queue()
    handle = run_in_thread(port=0, on_frame=replies.put)
    bus = can.Bus(interface="socketcand", host="127.0.0.1", port=handle.port, channel="can0")
    try:
        assert handle.wait_for_clients(1, 10.0)
        received = 0
        stop = threading.Event()

        def drain() -> None:
            nonlocal received
            while not stop.is_set():
                if bus.recv(0.05) is not None:
                    received += 1

        drainer = threading.Thread(target=drain, daemon=True)
        drainer.start()
        encode_us, broadcast_us = [], []
        for _ in range(REPEATS):
            start = time.perf_counter()
            for _ in range(FRAMES):
                encode_frame(frame, frame.timestamp)
            encode_us.append((time.perf_counter() - start) / FRAMES * 1e6)
            spent = 0.0
            for _ in range(FRAMES // BURST):
                t = time.perf_counter()
                for _ in range(BURST):  # the frames of one control cycle
                    handle.broadcast(frame)
                spent += time.perf_counter() - t
                time.sleep(0)  # let the loop and the client run, as between control cycles
            broadcast_us.append(spent / (FRAMES // BURST * BURST) * 1e6)
        deadline = time.monotonic() + 10.0
        expected = FRAMES // BURST * BURST * REPEATS
        while received < expected and time.monotonic() < deadline:
            time.sleep(0.01)
        stop.set()
        drainer.join()
        print(f"encode_frame (baseline):            {statistics.median(encode_us):7.2f} us/frame")
        print(
            f"broadcast() from another thread:    {statistics.median(broadcast_us):7.2f} us/frame "
            f"(bursts of {BURST}, time in the calls)"
        )
        print(
            f"ratio broadcast / encode:           {statistics.median(broadcast_us) / statistics.median(encode_us):7.2f}"
        )
        print(f"frames received by the client:      {received} of {expected}; dropped {handle.stats.dropped}")
        # client -> server (on_frame) -> broadcast -> client, the path of one command/reply
        rtt = []
        for _ in range(ROUND_TRIPS):
            t = time.perf_counter()
            bus.send(frame)
            replies.get(timeout=10.0)
            handle.broadcast(frame)
            bus.recv(10.0)
            rtt.append((time.perf_counter() - t) * 1e6)
        rtt.sort()
        print(
            f"round trip client->server->client:  median {rtt[len(rtt) // 2]:.0f} us, "
            f"p99 {rtt[int(len(rtt) * 0.99)]:.0f} us ({ROUND_TRIPS})"
        )
    finally:
        bus.shutdown()
        handle.stop()


if __name__ == "__main__":
    main()
