"""Load generation for the bus server: raw socketcand peers and the 1 kHz control pattern.

Used by the load tests (tests/test_wire_load.py) and the bus benchmark: :class:`RawPeer` is a
minimal socketcand client (no python-can) whose reader thread records every frame's
(CAN id, sequence number); :func:`control_elements` gives the ``< send >`` elements each
control sender (the master and both drives) emits in cycle k of the configured cyclic
traffic, the cycle number in the data so that a receiver can check order and loss.
"""

from __future__ import annotations

import re
import socket
import struct
import threading

from drivers.config import SeekerConfig

_FRAME = re.compile(rb"< frame ([0-9A-F]{3}) [0-9.]+ ([0-9A-F]*) >")
_U32 = struct.Struct("<I")
_U16 = struct.Struct("<H")


def send_element(arbitration_id: int, data: bytes) -> bytes:
    """The socketcand ``< send >`` element of a standard frame."""
    body = " ".join(f"{b:x}" for b in data)
    return f"< send {arbitration_id:03X} {len(data)} {body} >".encode()


def sequence_of(data: bytes) -> int:
    """The sequence number a generated frame carries: the SYNC counter byte (1 data byte),
    a u16 (2 or 3 bytes) or a u32 (4 bytes and more); 0 for an empty frame."""
    if len(data) == 0:
        return 0
    if len(data) == 1:
        return data[0]
    if len(data) < 4:
        return int(_U16.unpack_from(data)[0])
    return int(_U32.unpack_from(data)[0])


def sync_counter(k: int) -> int:
    """CiA 301 SYNC counter of cycle k (1..240)."""
    return k % 240 + 1


def control_elements(cfg: SeekerConfig, k: int) -> dict[str, bytes]:
    """What each control sender ("master", "drive1", "drive2") sends in cycle k: SYNC (with
    its counter) and the torque RPDOs from the master, each drive's synchronous TPDOs (a PDO
    with transmission type n every n-th cycle). Cycle number k in every PDO's first bytes."""
    out = {"master": send_element(cfg.control.sync_cob_id, bytes([sync_counter(k)]))}
    for i, d in enumerate(cfg.drives):
        frames = b""
        for pdo in (d.tpdo_motion, d.tpdo_status):
            assert pdo is not None
            n = pdo.every_n_syncs
            if n is not None and k % n == 0:
                frames += send_element(pdo.cob_id, _payload(k, pdo.data_bytes))
        out[f"drive{i + 1}"] = frames
        assert d.rpdo_torque is not None
        out["master"] += send_element(d.rpdo_torque.cob_id, _payload(k, d.rpdo_torque.data_bytes))
    return out


def _payload(k: int, size: int) -> bytes:
    if size >= 4:
        return _U32.pack(k & 0xFFFFFFFF) + bytes(size - 4)
    if size >= 2:
        return _U16.pack(k & 0xFFFF) + bytes(size - 2)
    return bytes([k & 0xFF])[:size]


class RawPeer:
    """A raw socketcand client on 127.0.0.1:port. raw=True enters rawmode and records every
    received frame in :attr:`seen` ({CAN id: [sequence numbers]}); raw=False opens the bus
    only (it may send, receives nothing, so it never has to read)."""

    def __init__(self, port: int, name: str, *, raw: bool = True, channel: str = "vcan0") -> None:
        self.name = name
        self.sock = socket.create_connection(("127.0.0.1", port))
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock.settimeout(5)
        self._expect(b"< hi >")
        self.sock.sendall(f"< open {channel} >".encode())
        self._expect(b"< ok >")
        if raw:
            self.sock.sendall(b"< rawmode >")
            self._expect(b"< ok >")
        host, peer_port = self.sock.getsockname()[:2]
        #: the name the bus server gives this client in its statistics
        self.address = f"{host}:{peer_port}"
        self.seen: dict[int, list[int]] = {}
        self._stop = False
        self._reader: threading.Thread | None = None
        if raw:
            self._reader = threading.Thread(target=self._read, name=f"peer-{name}", daemon=True)
            self._reader.start()

    def _expect(self, reply: bytes) -> None:
        got = self.sock.recv(256)
        if got != reply:
            self.sock.close()
            raise ConnectionError(f"{self.name}: expected {reply!r} from the server, got {got!r}")

    def _read(self) -> None:
        buf = b""
        self.sock.settimeout(0.2)
        while not self._stop:
            try:
                chunk = self.sock.recv(1 << 16)
            except TimeoutError:
                continue
            except OSError:
                return
            if not chunk:
                return
            buf += chunk
            cut = buf.rfind(b">") + 1
            for ident, data in _FRAME.findall(buf[:cut]):
                seq = sequence_of(bytes.fromhex(data.decode()))
                self.seen.setdefault(int(ident, 16), []).append(seq)
            buf = buf[cut:]

    def send(self, elements: bytes) -> None:
        """Send raw protocol text (one or more elements)."""
        self.sock.sendall(elements)

    def close(self) -> None:
        self._stop = True
        if self._reader is not None:
            self._reader.join(5)
        self.sock.close()
