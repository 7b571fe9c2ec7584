"""CANopen CiA 402 master for the current amplifiers (python-can + canopen).

Public API
----------
codec : pure wire formats (RPDO1, TPDO1, EMCY, statusword, current scaling)
bringup : discovery and configuration of one drive (what it has, then what to write)
cyclic : the cycle's frames per transport (SLCAN text, SocketCAN frames, python-can's send), built in place
scaling : the basis of 0x6071 and its cross-checks (``build_scaling``)
AmplifierConfig, DriveAxisConfig, TorqueBasis : frozen configuration
Cia402Drive : one node; CurrentAmplifierPair : both axes (``drivers.roles.CurrentAmplifiers``)
open_bus : python-can buses with ``ignore_config=True``; socketcan_problem : can SocketCAN be used here
eds_path : the EDS file of the emulated drive
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from drivers.cia402.bringup import DriveDictionary, Identity
from drivers.cia402.bus import open_bus, socketcan_problem
from drivers.cia402.codec import (
    Controlword,
    DriveState,
    Emergency,
    TorqueBasis,
    TorqueScaling,
    Tpdo1,
    current_to_target_torque,
    decode_emcy,
    decode_rpdo1,
    decode_state,
    decode_tpdo1,
    emcy_text,
    encode_emcy,
    encode_rpdo1,
    encode_tpdo1,
    target_torque_to_current,
)
from drivers.cia402.config import AmplifierConfig, DriveAxisConfig
from drivers.cia402.drive import Cia402Drive
from drivers.cia402.pair import CurrentAmplifierPair
from drivers.cia402.scaling import RatedValues, build_scaling


def eds_path() -> Path:
    """Path of ``emulated_drive.eds`` (package data), for ``canopen.LocalNode``/``RemoteNode``."""
    return Path(str(resources.files("drivers.cia402").joinpath("emulated_drive.eds")))


__all__ = [
    "AmplifierConfig",
    "Cia402Drive",
    "Controlword",
    "CurrentAmplifierPair",
    "DriveAxisConfig",
    "DriveDictionary",
    "DriveState",
    "Emergency",
    "Identity",
    "RatedValues",
    "TorqueBasis",
    "TorqueScaling",
    "Tpdo1",
    "build_scaling",
    "current_to_target_torque",
    "decode_emcy",
    "decode_rpdo1",
    "decode_state",
    "decode_tpdo1",
    "eds_path",
    "emcy_text",
    "encode_emcy",
    "encode_rpdo1",
    "encode_tpdo1",
    "open_bus",
    "socketcan_problem",
    "target_torque_to_current",
]
