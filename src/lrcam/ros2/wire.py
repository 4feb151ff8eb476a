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
from collections.abc import Callable, Iterable
from typing import Any

from cyclonedds.core import DDSException, Listener, Policy, Qos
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

    def flush(self, timeout_s: float = 1.0, writers: Iterable[DataWriter] | None = None
              ) -> dict[DataWriter, str | None]:
        """:func:`wait_for_acks` on ``writers`` (default: every writer of this participant)."""
        return wait_for_acks(self.entities if writers is None else writers, timeout_s)


def wait_for_acks(writers: Iterable[Any], timeout_s: float) -> dict[Any, str | None]:
    """Wait until the reliable readers matched to each DataWriter among ``writers``
    acknowledged what it wrote, at most ``timeout_s`` in all, every writer for the whole of it:
    one reader that vanished (its process killed, its robot switched off: still matched until
    its lease runs out) does not cut the others' wait short. Returns, per writer, None when
    acknowledged, else why not; never raises."""
    pending = [w for w in writers if isinstance(w, DataWriter)]
    result: dict[Any, str | None] = {}
    end = time.monotonic() + timeout_s
    while True:
        for w in list(pending):
            acked, error = acknowledged(w)
            if acked or error is not None:
                result[w] = error
                pending.remove(w)
        if not pending or time.monotonic() >= end:
            break
        time.sleep(min(_ACK_POLL_S, max(end - time.monotonic(), 0.0)))
    for w in pending:
        result[w] = f"not acknowledged within {timeout_s:g} s"
    return result


def matched_readers(writer: DataWriter) -> int | None:
    """How many readers ``writer`` is matched to now (None if Cyclone DDS cannot say)."""
    try:
        return len(writer.get_matched_subscriptions())
    except Exception:
        return None


# How often flush asks the writers still waiting for acknowledgements.
_ACK_POLL_S = 0.01


def acknowledged(writer: DataWriter) -> tuple[bool, str | None]:
    """Whether every reliable reader matched to ``writer`` acknowledged all it wrote, asked
    without waiting: (True, None), (False, None) not yet, or (False, the error) when Cyclone DDS
    returned an error. cyclonedds 11.0.1's ``DataWriter.wait_for_acks`` raises AttributeError
    ("type object 'Exception' has no attribute 'DDS_RETCODE_TIMEOUT'") instead of returning
    False whenever the C call returns non-zero (it looks the code up on ``Exception``, not
    ``DDSException``): that reads as not acknowledged yet."""
    try:
        ok = writer.wait_for_acks(0)
    except AttributeError as err:  # the binding's bug: a non-zero return code
        if "DDS_RETCODE" not in str(err):
            return False, f"{type(err).__name__}: {err}"
        return False, None
    except DDSException as err:
        if err.code == DDSException.DDS_RETCODE_TIMEOUT:
            return False, None
        return False, f"{type(err).__name__}: {err}"
    except Exception as err:  # anything else the binding raises: no answer from this writer
        return False, f"{type(err).__name__}: {err}"
    return bool(ok), None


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
