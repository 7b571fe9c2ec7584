"""A drive's error history, and the fault reset an operator asks for.

What a drive keeps about its errors (read by SDO, nothing changed):

- 0x6041 statusword and its CiA 402 state (fault: bit 3);
- 0x1001 error register (CiA 301: bit 0 generic, 1 current, 2 voltage,
  3 temperature, 4 communication, 5 device profile, 7 manufacturer);
- 0x603F error code (CiA 402, optional): the code of the fault the drive is
  in, 0 when none;
- 0x1003 pre-defined error field (CiA 301, optional): sub 0 the number of
  entries, sub 1 the newest; each entry's low 16 bits are the EMCY error
  code, the high 16 bits manufacturer information.

:func:`reset_fault` is the rising edge of controlword bit 7
(:meth:`~drivers.cia402.drive.Cia402Drive.fault_reset`) and, on request,
writing 0 to 0x1003 sub 0 (which empties the history). Nothing here runs
on its own: the master never resets a drive unless told to.
"""

from __future__ import annotations

from dataclasses import dataclass

from drivers.cia402.codec import DriveState, decode_state
from drivers.cia402.drive import Cia402Drive
from drivers.cia402.emcy import emcy_text
from drivers.cia402.sdo import U8, U16, U32

__all__ = ["HISTORY_READ_LIMIT", "ErrorHistory", "read_errors", "reset_fault"]

#: At most this many 0x1003 entries are read (CiA 301 allows 254; drives keep 4 to 16).
HISTORY_READ_LIMIT = 16


@dataclass(frozen=True)
class ErrorHistory:
    """What one drive says about its errors (see the module docstring).

    Attributes
    ----------
    node_id : the drive's node id
    statusword : 0x6041
    state : its CiA 402 state
    error_register : 0x1001 (None: not readable)
    error_code : 0x603F (None: the drive has no such object)
    history : 0x1003 entries, newest first (None: the drive has no 0x1003)
    history_count : 0x1003 sub 0 (may exceed ``len(history)``: see :data:`HISTORY_READ_LIMIT`)
    """

    node_id: int
    statusword: int
    state: DriveState
    error_register: int | None
    error_code: int | None
    history: tuple[int, ...] | None
    history_count: int = 0

    @property
    def in_fault(self) -> bool:
        """The drive is in fault (or its fault reaction): it needs a fault reset."""
        return self.state in (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE)

    def lines(self) -> list[str]:
        """A readable description, one line per item."""
        out = [f"statusword 0x{self.statusword:04X} ({self.state.value})"]
        if self.error_register is not None:
            out.append(f"error register 0x1001 = 0x{self.error_register:02X}")
        if self.error_code is None:
            out.append("error code 0x603F: not in this drive's dictionary")
        else:
            text = emcy_text(self.error_code) if self.error_code else "0x0000 (no error)"
            out.append(f"error code 0x603F = {text}")
        if self.history is None:
            out.append("error history 0x1003: not in this drive's dictionary")
        elif not self.history:
            out.append("error history 0x1003: empty")
        else:
            more = self.history_count - len(self.history)
            out.append(
                f"error history 0x1003, {self.history_count} entries, newest first"
                + (f" ({more} older ones not read)" if more > 0 else "")
                + ":"
            )
            for sub, entry in enumerate(self.history, start=1):
                code, info = entry & 0xFFFF, entry >> 16
                vendor = f", manufacturer info 0x{info:04X}" if info else ""
                out.append(f"  {sub}: {emcy_text(code)}{vendor}")
        return out


def read_errors(drive: Cia402Drive) -> ErrorHistory:
    """Read a drive's statusword, error register, error code and error history (SDO only).

    Raises
    ------
    AmplifierTimeoutError
        The drive does not answer.
    AmplifierSdoAbortError
        It refuses a read of an object it has.
    BusError
        A frame cannot be sent.
    """
    sw = drive.sdo_read(0x6041, 0, U16)
    register = drive.sdo_read_optional(0x1001, 0, U8)
    code = drive.sdo_read_optional(0x603F, 0, U16)
    count = drive.sdo_read_optional(0x1003, 0, U8)
    history = None
    if count is not None:
        history = tuple(drive.sdo_read(0x1003, sub, U32) for sub in range(1, min(count, HISTORY_READ_LIMIT) + 1))
    return ErrorHistory(drive.node_id, sw, decode_state(sw), register, code, history, count or 0)


def reset_fault(drive: Cia402Drive, clear_history: bool = False) -> ErrorHistory:
    """Fault reset (controlword bit 7, rising edge), optionally empty 0x1003; what the drive says after.

    A drive that is not in fault is only brought to "switch on disabled" (the
    reset edge does nothing there). The drive stays disabled: the next
    session enables it.

    Parameters
    ----------
    drive : the drive (configured or not: only SDO is used)
    clear_history : also write 0 to 0x1003 sub 0

    Raises
    ------
    AmplifierFaultError
        The drive stays in fault (the cause is still there).
    AmplifierTimeoutError, AmplifierSdoAbortError, BusError
        As for any SDO access (a drive without 0x1003 refuses the clear).
    """
    drive.fault_reset()
    if clear_history:
        drive.sdo_write(0x1003, 0, U8, 0, hint="writing 0 to 0x1003 sub 0 clears the error history")
    return read_errors(drive)
