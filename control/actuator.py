"""What the cycle's torques do: drive the arm, or (a dry run) nothing at all.

The choice is made once, when the trial is set up (:func:`actuator_for`), and the rest of the
controller asks the actuator instead of carrying a flag:

- :class:`TorqueActuator`: bring-up enables the drives, the computed torques are sent, a
  statusword other than OPERATION ENABLED is a drive fault, the tracking error is checked and
  a controlled stop brakes the arm to rest;
- :class:`DryRunActuator`: the drives stay disabled (SWITCH ON DISABLED) and every torque
  RPDO carries 0; the loop still computes, and records, what it *would* have commanded. Nothing
  moves, so there is nothing to track and nothing to brake: the trial ends with
  :data:`~control.safety.StopReason.DRY_RUN` when the reference has run its course, or at
  once on a fault.
"""

from __future__ import annotations

from typing import Protocol

#: the dry run's label in the log (events, and the meaning of the recorded torques)
DRY_RUN_NOTE = (
    "dry run: the drives stay disabled and every torque RPDO carries 0; the commanded torques "
    "recorded (/joint_states torque_cmd_nm) are what the controller would have sent at the "
    "measured state of an arm that does not move"
)


class Actuator(Protocol):
    """The torque side of the cycle (see the module docstring)."""

    #: True for a dry run (drives disabled, zero torque sent)
    dry_run: bool
    #: bring-up enables the drives; the arm moves under the computed torque
    enables_drives: bool

    def sent_nm(self, tau_nm: float) -> float:
        """The joint torque [N·m] actually sent for a computed torque ``tau_nm``."""
        ...


class TorqueActuator:
    """The real actuator: the computed torques go to the enabled drives."""

    dry_run = False
    enables_drives = True

    def sent_nm(self, tau_nm: float) -> float:
        return tau_nm


class DryRunActuator:
    """A dry run: the drives stay disabled and are sent zero torque."""

    dry_run = True
    enables_drives = False

    def sent_nm(self, tau_nm: float) -> float:
        return 0.0


def actuator_for(dry_run: bool) -> Actuator:
    """The actuator of a trial: :class:`DryRunActuator` for a dry run, else the real one."""
    return DryRunActuator() if dry_run else TorqueActuator()
