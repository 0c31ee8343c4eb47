"""The exception tree of seeker (everything below :mod:`planner`).

::

    SeekerError                      base of every error seeker raises on purpose
    ├── ConfigError (ValueError)     a configuration value or CLI option is wrong; names key and fix
    ├── BusError                     a CAN bus cannot be opened, or died under us
    ├── ProtocolError                a frame or a protocol exchange broke the rules
    │   └── FrameError               one frame has the wrong id, length or content (decoders)
    ├── DeviceError                  a node is missing, silent, or refuses (SDO abort, bad state)
    │   ├── IdentityMismatchError    0x1018 identity differs from the configuration
    │   └── BringUpError             the CiA 402 / NMT bring-up did not reach its target state
    └── TrialError                   a trial is refused before it starts (coin outside the path,
                                     runout too short, torque limits exceeded)

:mod:`planner` imports nothing of ours and has its own root, ``planner.errors.PlanningError``
(a ``ValueError``). Inside the 1 kHz cycle nothing raises: faults become status codes
(``control`` stop reasons) and are reported after the cycle ends.
"""

from __future__ import annotations


class SeekerError(Exception):
    """Base class of every error raised on purpose by seeker's drivers, control, sim and tools."""


class ConfigError(SeekerError, ValueError):
    """A configuration value (file key or CLI option) is invalid.

    The message names the key, the offending value, and what is allowed.
    """

    def __init__(self, key: str, value: object, allowed: str) -> None:
        self.key = key
        self.value = value
        self.allowed = allowed
        super().__init__(f"{key} = {value!r} is invalid: {allowed}")


class BusError(SeekerError):
    """A CAN bus could not be opened or failed while in use."""


class ProtocolError(SeekerError):
    """A protocol exchange or a frame broke the rules of CAN/CANopen/socketcand."""


class FrameError(ProtocolError):
    """A single frame could not be decoded: wrong id, wrong length or invalid content.

    Decoders raise it outside the cycle; the cycle counts such frames instead.
    """

    def __init__(self, message: str, arbitration_id: int | None = None) -> None:
        self.arbitration_id = arbitration_id
        super().__init__(message)


class DeviceError(SeekerError):
    """A CANopen node is missing, silent, aborted an SDO, or is in the wrong state."""

    def __init__(self, message: str, node_id: int | None = None) -> None:
        self.node_id = node_id
        super().__init__(message)


class IdentityMismatchError(DeviceError):
    """The identity object 0x1018 of a node differs from what the configuration expects."""


class BringUpError(DeviceError):
    """NMT or the CiA 402 state machine did not reach the requested state in time."""


class TrialError(SeekerError):
    """A trial was refused before any torque was commanded (the message says why and how to fix)."""
