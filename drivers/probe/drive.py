"""Checks of a drive's parameters: supported modes 0x6502, mode 0x6060, rated torque 0x6076,
max torque 0x6072, encoder resolution 0x608F, the position read back in joint units."""

from __future__ import annotations

import math

from drivers.cia402 import Obj, OperationMode
from drivers.config import DriveConfig
from drivers.probe.checker import Checker, SdoFailure, read
from drivers.probe.expected import ExpectedNode
from drivers.probe.report import FindingKind
from drivers.units import joint_rad_from_counts

#: CiA 402 position encoder resolution: sub 1 encoder increments, sub 2 motor revolutions
ENCODER_RESOLUTION = 0x608F
#: CiA 402 supported drive modes 0x6502: bit 9 = cyclic synchronous torque (mode 10)
CST_SUPPORTED_BIT = 1 << 9


def _check_modes(chk: Checker, exp: ExpectedNode) -> bool:
    modes = chk.read("supported modes", Obj.SUPPORTED_DRIVE_MODES, 0)
    if modes is None:
        return False
    cst = bool(modes & CST_SUPPORTED_BIT)
    chk.report.readings["supported modes"] = f"0x{modes:08X} (CST {'yes' if cst else 'no'})"
    if not cst:
        chk.add(
            FindingKind.CST_UNSUPPORTED,
            "bit 9 set (cyclic synchronous torque)",
            f"0x{modes:08X}",
            f"{exp.label}: supported drive modes 0x6502 = 0x{modes:08X} lacks cyclic "
            "synchronous torque (bit 9); seeker needs mode 10",
        )
    mode = chk.read("mode", Obj.MODES_OF_OPERATION, 0, required=False)
    if mode is not None:
        try:
            mode_name = OperationMode(mode).name
        except ValueError:
            mode_name = "manufacturer-specific"
        chk.report.readings["mode"] = f"{mode} ({mode_name})"
        if mode != OperationMode.CYCLIC_SYNC_TORQUE:
            chk.dirty.add("mode")
    return cst


def _check_torques(chk: Checker, exp: ExpectedNode, drive: DriveConfig) -> None:
    rated = chk.read("rated torque", Obj.RATED_TORQUE, 0)
    want_rated = round(drive.rated_torque_nm * 1000)
    if rated is not None:
        chk.report.readings["rated torque"] = f"{rated / 1000:.3f} N·m"
        if rated != want_rated:
            chk.add(
                FindingKind.RATED_TORQUE_MISMATCH,
                f"{want_rated} mN·m",
                f"{rated} mN·m",
                f"{exp.label}: rated torque 0x6076 = {rated / 1000:.3f} N·m, configured "
                f"nodes.{exp.name}.rated_torque_nm = {drive.rated_torque_nm}; torque commands "
                "would be scaled wrongly",
            )
    max_t = chk.read("max torque", Obj.MAX_TORQUE, 0)
    if max_t is not None:
        chk.report.readings["max torque"] = f"{max_t} ‰"
        if max_t != drive.max_torque_permille:
            chk.dirty.add("max_torque")
            chk.add(
                FindingKind.MAX_TORQUE_MISMATCH,
                f"{drive.max_torque_permille} ‰",
                f"{max_t} ‰",
                f"{exp.label}: max torque 0x6072 = {max_t} ‰ of rated, configured "
                f"{drive.max_torque_permille} ‰",
            )


def check_encoder(chk: Checker, exp: ExpectedNode, drive: DriveConfig) -> None:
    inc = read(chk.device, ENCODER_RESOLUTION, 1)
    revs = read(chk.device, ENCODER_RESOLUTION, 2)
    if isinstance(inc, SdoFailure) or isinstance(revs, SdoFailure) or revs == 0:
        why = str(inc if isinstance(inc, SdoFailure) else revs)
        chk.report.readings["encoder"] = f"unknown ({why})"
        chk.add(
            FindingKind.ENCODER_RESOLUTION_UNKNOWN,
            f"{drive.encoder_counts_per_rev} counts/rev",
            "unknown",
            f"{exp.label}: encoder resolution 0x608F not readable ({why}); check "
            f"nodes.{exp.name}.encoder_counts_per_rev against the drive's manual",
        )
        return
    counts = inc / revs
    shown = f"{inc // revs}" if inc % revs == 0 else f"{counts:.3f}"
    chk.report.readings["encoder"] = f"{shown} counts/rev"
    if counts != drive.encoder_counts_per_rev:
        chk.add(
            FindingKind.ENCODER_RESOLUTION_MISMATCH,
            f"{drive.encoder_counts_per_rev} counts/rev",
            f"{shown} counts/rev",
            f"{exp.label}: encoder resolution 0x608F = {inc}/{revs} = {shown} counts/rev, "
            "configured "
            f"nodes.{exp.name}.encoder_counts_per_rev = {drive.encoder_counts_per_rev}",
        )


def check_drive(chk: Checker, exp: ExpectedNode, drive: DriveConfig) -> bool:
    """Supported modes, rated/max torque, encoder, position. False: not writable."""
    writable = _check_modes(chk, exp)
    _check_torques(chk, exp, drive)
    check_encoder(chk, exp, drive)
    counts = chk.read("position", Obj.POSITION_ACTUAL, 0, required=False)
    if counts is not None:
        q_rad = joint_rad_from_counts(drive, counts)
        chk.report.readings["position"] = (
            f"{counts} counts = {q_rad:+.4f} rad ({math.degrees(q_rad):+.2f}°) with the "
            "configured encoder, direction and offset"
        )
    return writable
