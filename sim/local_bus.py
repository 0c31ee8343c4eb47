"""A python-can bus on a :class:`~sim.bus_server.LocalPort`: in-process nodes, no TCP hop.

``LocalBus(server.attach_local("drives"))`` behaves like any python-can bus (``recv``,
``send``, filters, ``can.Notifier``, ``canopen.Network(bus)``), with the bus server's CAN
semantics: frames from everyone else, in the global order, never its own (unless
``receive_own_messages=True``, python-can's option).
"""

from __future__ import annotations

import queue
from typing import Any

import can

from sim.bus_server import LocalPort


class LocalBus(can.BusABC):
    """python-can bus over a LocalPort of an embedded BusServer (it takes over the port's
    ``on_frame``: received frames queue up for :meth:`recv`)."""

    def __init__(
        self,
        port: LocalPort,
        channel: str | None = None,
        can_filters: can.typechecking.CanFilters | None = None,
        receive_own_messages: bool = False,
        **kwargs: Any,
    ) -> None:
        self._port = port
        self._queue: queue.SimpleQueue[can.Message] = queue.SimpleQueue()
        self._receive_own = receive_own_messages
        self.channel = channel if channel is not None else port.name
        self.channel_info = f"local port {port.name!r} of the seeker bus server"
        port.on_frame = self._queue.put
        super().__init__(channel=self.channel, can_filters=can_filters, **kwargs)

    @property
    def port(self) -> LocalPort:
        return self._port

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """python-can's ``recv``; without filters straight from the queue (the frames are
        already the bus's: nothing to filter or retry)."""
        if self._filters:
            return super().recv(timeout)
        return self._recv_internal(timeout)[0]

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        try:
            if timeout is None:
                return self._queue.get(), False
            if timeout <= 0:
                return self._queue.get_nowait(), False
            return self._queue.get(timeout=timeout), False
        except queue.Empty:
            return None, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Put ``msg`` on the bus (never blocks; CanOperationError once the port is closed,
        or with error_code ENOBUFS while its transmit queue is full)."""
        if self._port.closed:
            raise can.CanOperationError(f"local port {self._port.name!r} is closed")
        self._port.send(msg)
        if self._receive_own:
            self._queue.put(
                can.Message(
                    timestamp=msg.timestamp,
                    arbitration_id=msg.arbitration_id,
                    is_extended_id=msg.is_extended_id,
                    data=bytes(msg.data),
                    is_rx=False,
                    channel=self.channel,
                )
            )

    def send_frame(self, cob_id: int, data: bytes) -> None:
        """:meth:`send` of a standard data frame (COB-ID, data) without a Message object (the
        simulated nodes' hot path); the same errors."""
        if self._port.closed:
            raise can.CanOperationError(f"local port {self._port.name!r} is closed")
        self._port.send_frame(cob_id, data)
        if self._receive_own:
            self._queue.put(
                can.Message(
                    arbitration_id=cob_id,
                    is_extended_id=False,
                    data=bytes(data),
                    is_rx=False,
                    channel=self.channel,
                )
            )

    def shutdown(self) -> None:
        """Detach the port and stop periodic tasks."""
        self._port.on_frame = None
        self._port.close()
        super().shutdown()
