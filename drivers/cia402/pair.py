"""The two axes' current amplifiers on one injected bus (``drivers.roles.CurrentAmplifiers``)."""

from __future__ import annotations

import logging

import can
import canopen

from drivers.cia402.codec import HEARTBEAT_COB_BASE, NMT_OPERATIONAL, SYNC_COB_ID
from drivers.cia402.config import AmplifierConfig
from drivers.cia402.drive import Cia402Drive
from drivers.cia402.slcan import SlcanBus
from drivers.errors import AmplifierError, BusError

logger = logging.getLogger(__name__)


class CurrentAmplifierPair:
    """Azimuth and elevation CiA 402 drives driven cyclically on one bus.

    The bus is injected and stays the caller's: :meth:`close` stops the
    notifier and the heartbeat but does not shut the bus down.

    Parameters
    ----------
    bus : an open python-can bus (see :func:`drivers.cia402.bus.open_bus`)
    config : node ids, gains and timing

    Attributes
    ----------
    az, el : the two :class:`Cia402Drive`
    network : the ``canopen.Network`` on the bus
    clamped_az, clamped_el : whether the last :meth:`send_currents` clamped
    """

    def __init__(self, bus: can.BusABC, config: AmplifierConfig) -> None:
        self._bus = bus
        self._config = config
        self._channel = str(getattr(bus, "channel_info", bus))
        self.network = canopen.Network(bus)
        self.az = Cia402Drive(self.network, config.az, config)
        self.el = Cia402Drive(self.network, config.el, config)
        self._notifier = can.Notifier(bus, self.network.listeners, timeout=0.1)
        self.network.notifier = self._notifier
        self._sync = can.Message(arbitration_id=SYNC_COB_ID, data=b"", is_extended_id=False)
        self._heartbeat_msg = can.Message(
            arbitration_id=HEARTBEAT_COB_BASE + config.master_node_id,
            data=bytes([NMT_OPERATIONAL]),
            is_extended_id=False,
        )
        # A serial-line adapter takes the three cyclic frames in one write:
        # one system call instead of three on the hot path, order kept.
        self._send_frames = bus.send_frames if isinstance(bus, SlcanBus) else None
        self._heartbeat: can.broadcastmanager.CyclicSendTaskABC | None = None
        self.clamped_az = False
        self.clamped_el = False
        self._closed = False

    # --- reception ----------------------------------------------------------
    def _drain(self) -> None:
        """Dispatch the frames already received (TPDO1, EMCY) in this thread.

        The notifier thread dispatches frames too, but a control loop that
        holds the GIL can starve it for tens of milliseconds; draining here
        makes every TPDO and EMCY count at the next cycle whatever the
        scheduler does.
        """
        recv = self._bus.recv
        notify = self.network.notify
        msg = recv(0.0)
        while msg is not None:
            notify(msg.arbitration_id, msg.data, msg.timestamp)
            msg = recv(0.0)

    # --- heartbeat ---------------------------------------------------------
    @property
    def heartbeat_running(self) -> bool:
        """True while the master's heartbeat is being produced."""
        return self._heartbeat is not None

    def start_heartbeat(self) -> None:
        """Produce the master's heartbeat (0x700 + master id, 0x05) periodically.

        Raises
        ------
        BusError
            The periodic task cannot be started.
        """
        if self._heartbeat is not None:
            return
        try:
            self._heartbeat = self._bus.send_periodic(
                self._heartbeat_msg, self._config.master_heartbeat_period_s
            )
        except (can.CanError, NotImplementedError) as exc:
            raise BusError(f"{self._channel}: cannot start the master heartbeat: {exc}") from exc

    def stop_heartbeat(self) -> None:
        """Stop the master's heartbeat (the drives' consumers will time out)."""
        task, self._heartbeat = self._heartbeat, None
        if task is not None:
            task.stop()

    # --- role: CurrentAmplifiers -------------------------------------------
    def configure(self) -> None:
        """Bring-up of both drives (NMT pre-operational, SDO set-up, read-back).

        Raises
        ------
        AmplifierTimeoutError, AmplifierConfigError, BusError
            From :meth:`Cia402Drive.configure`.
        """
        self.az.configure()
        self.el.configure()

    def enable(self) -> None:
        """Configure if needed, start the heartbeat, NMT start, enable both drives.

        Raises
        ------
        AmplifierTimeoutError, AmplifierFaultError, AmplifierEmergencyError,
        AmplifierConfigError, BusError
            From the bring-up and the enable sequence of either drive.
        """
        self.start_heartbeat()
        for drive in (self.az, self.el):
            if drive.scaling is None:
                drive.configure()
            drive.start()
            drive.enable()

    def send_currents(self, current_az_A: float, current_el_A: float) -> None:
        """Send both RPDO1 frames and one SYNC.

        Parameters
        ----------
        current_az_A, current_el_A : current references i_ref [A] (eq 11),
            scaled and clamped per :func:`drivers.cia402.codec.current_to_target_torque`

        Raises
        ------
        AmplifierFaultError
            A drive is not enabled or left "operation enabled".
        AmplifierEmergencyError
            A drive sent an EMCY.
        AmplifierTimeoutError
            A drive's TPDO1 stopped.
        AmplifierCommandError
            A current is NaN.
        BusError
            A frame cannot be sent.
        """
        az = self.az
        el = self.el
        try:
            self._drain()
        except can.CanError as exc:
            raise BusError(f"{self._channel}: cannot receive: {exc}") from exc
        az.check()
        el.check()
        self.clamped_az = az.pack_current(current_az_A)
        self.clamped_el = el.pack_current(current_el_A)
        try:
            if self._send_frames is not None:
                self._send_frames((az.rpdo, el.rpdo, self._sync))
            else:
                send = self._bus.send
                send(az.rpdo)
                send(el.rpdo)
                send(self._sync)
        except can.CanError as exc:
            raise BusError(f"{self._channel}: cyclic frames not sent: {exc}") from exc

    def quick_stop(self) -> None:
        """Quick stop both drives (each is attempted even if the other fails).

        Raises
        ------
        AmplifierError, BusError
            The first failure, after both were attempted.
        """
        first: Exception | None = None
        for drive in (self.az, self.el):
            try:
                drive.quick_stop()
            except (AmplifierError, BusError) as exc:
                first = first or exc
        if first is not None:
            raise first

    def fault_reset(self) -> None:
        """Fault reset both drives.

        Raises
        ------
        AmplifierTimeoutError, AmplifierFaultError, AmplifierConfigError, BusError
            From :meth:`Cia402Drive.fault_reset`.
        """
        self.az.fault_reset()
        self.el.fault_reset()

    def disable(self) -> None:
        """Zero current and disable both drives; never raises.

        Sends RPDO1 "disable voltage, 0 torque" and a SYNC, then "disable
        voltage" by SDO to each drive; failures (dead bus, silent drive) are
        logged, not raised. The heartbeat keeps running (see :meth:`close`).
        """
        for drive in (self.az, self.el):
            drive.disarm("disabled")
        try:
            self._bus.send(self.az.rpdo)
            self._bus.send(self.el.rpdo)
            self._bus.send(self._sync)
        except can.CanError as exc:
            logger.warning("%s: disable frames not sent: %s", self._channel, exc)
        for drive in (self.az, self.el):
            try:
                drive.disable()
            except (AmplifierError, BusError) as exc:
                logger.warning("disable: %s", exc)

    def close(self) -> None:
        """Stop the heartbeat and the notifier; the injected bus stays open."""
        if self._closed:
            return
        self._closed = True
        self.stop_heartbeat()
        self._notifier.stop(timeout=1.0)
        self.az.close()
        self.el.close()


__all__ = ["CurrentAmplifierPair"]
