"""The DDS side of the ROS 2 nodes: one participant, ROS 2's topic names and QoS, the fixed-rate
loop with its shutdown signals, and ROS 2-style log lines. See docs/ros.md for the QoS choices.

Readers are best-effort, keep last 1 (they connect to reliable and best-effort writers, and a
late tick sees the newest sample); writers are reliable, keep last 10, volatile (ROS 2's default
profile, which a reliable subscriber such as a TurtleBot3's ``cmd_vel`` needs).
"""

from __future__ import annotations

import math
import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from cyclonedds.core import Listener, Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.internal import InvalidSample
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration

from lrcam.ros2 import dds_topic

# XCDR1 only: the encoding of ROS 2's middlewares (an XCDR2-only endpoint would not match them).
_XCDR1 = Policy.DataRepresentation(use_cdrv0_representation=True)
BEST_EFFORT_WRITER_QOS = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(depth=10),
                             Policy.Durability.Volatile, _XCDR1)
WRITER_QOS = Qos(Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)),
                 Policy.History.KeepLast(depth=10), Policy.Durability.Volatile, _XCDR1)
RELIABLE_READER_QOS = Qos(Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)),
                          Policy.History.KeepLast(depth=10), Policy.Durability.Volatile, _XCDR1)
READER_QOS = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(depth=1),
                 Policy.Durability.Volatile, _XCDR1)

OnSample = Callable[[Any, float], None]  # (the sample, or the Exception reading it; receipt time)


def log(level: str, node: str, text: str) -> None:
    """One line on stderr in ROS 2's console format: ``[LEVEL] [wall time] [node]: text``."""
    print(f"[{level}] [{time.time():.3f}] [{node}]: {text}", file=sys.stderr, flush=True)


class Wire:
    """One DDS participant in ``domain_id`` (Cyclone DDS reads ``CYCLONEDDS_URI`` itself)."""

    def __init__(self, domain_id: int) -> None:
        self.participant = DomainParticipant(domain_id)
        self.topics: dict[str, Topic] = {}
        self.entities: list[Any] = []

    def _topic(self, namespace: str, name: str, kind: type) -> Topic:
        full = dds_topic(namespace, name)
        if full not in self.topics:
            self.topics[full] = Topic(self.participant, full, kind)
        return self.topics[full]

    def writer(self, namespace: str, name: str, kind: type, reliable: bool = True
               ) -> DataWriter:
        qos = WRITER_QOS if reliable else BEST_EFFORT_WRITER_QOS
        w = DataWriter(self.participant, self._topic(namespace, name, kind), qos=qos)
        self.entities.append(w)
        return w

    def reader(self, namespace: str, name: str, kind: type, on_sample: OnSample,
               reliable: bool = False) -> DataReader:
        """Calls ``on_sample(latest sample, receipt time)`` from a DDS thread for each batch of
        samples (or the exception that reading them raised)."""

        def available(reader: DataReader) -> None:
            now = time.time()
            try:
                got = [s for s in reader.take(N=16) if not isinstance(s, InvalidSample)]
            except Exception as err:  # a sample that does not decode
                on_sample(err, now)
                return
            if got:
                on_sample(got[-1], now)

        qos = RELIABLE_READER_QOS if reliable else READER_QOS
        r = DataReader(self.participant, self._topic(namespace, name, kind), qos=qos,
                       listener=Listener(on_data_available=available))
        self.entities.append(r)
        return r

    def flush(self, timeout_s: float = 1.0) -> None:
        """Wait until every reliable reader acknowledged what the writers sent (at most
        ``timeout_s`` in all)."""
        end = time.monotonic() + timeout_s
        for e in self.entities:
            if isinstance(e, DataWriter):
                left = max(end - time.monotonic(), 0.0)
                e.wait_for_acks(duration(seconds=left))


class _Terminated(Exception):
    pass


def _on_sigterm(signum: int, frame: Any) -> None:
    raise _Terminated


def spin(rate_hz: float, tick: Callable[[], None]) -> int:
    """Call ``tick`` at ``rate_hz`` until SIGINT (exit code 130) or SIGTERM (143)."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _on_sigterm)
    period = 1.0 / rate_hz
    due = time.monotonic()
    try:
        while True:
            tick()
            due += period
            late = time.monotonic() - due
            if late > period:  # more than a period behind: start again from now
                due += period * math.floor(late / period)
            time.sleep(max(due - time.monotonic(), 0.0))
    except KeyboardInterrupt:
        return 128 + int(signal.SIGINT)
    except _Terminated:
        return 128 + int(signal.SIGTERM)
