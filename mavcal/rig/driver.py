"""Three XL330-M288-T servos on one Dynamixel Protocol 2.0 bus, through the official dynamixel-sdk.

What the rig needs and nothing more: ping and model check, configuration (extended position mode,
velocity-based trapezoid profiles), one sync-write for the three goals, one sync-read of the block
120..135 (tick, moving, moving status, PWM, current, velocity, position) with the status packets'
Alert bit watched, bounded retries of lost status packets. Every failure is a RigError naming the joint.

The SDK polls its serial port in a non-blocking busy loop while it waits for a reply (deps.md §2):
our port handler gives pyserial a small read timeout, so that loop blocks in select() instead. It also
locks the port (flock), so that nothing else of mavcal talks on a bus in use.
All values in and out are in servo units (steps, velocity units); :mod:`mavcal.rig.runner` converts.
"""

from __future__ import annotations

import termios
import time
from dataclasses import dataclass

import dynamixel_sdk as dxl
import numpy as np
import serial

from mavcal.errors import HardwareError, RigError
from mavcal.rig.config import BAUD_RATES

MODEL_XL330_M288 = 1200

# Control table of the XL330-M288-T (ROBOTIS e-manual).
ADDR_ID = 7
ADDR_BAUD_RATE = 8
ADDR_RETURN_DELAY = 9
ADDR_DRIVE_MODE = 10
ADDR_OPERATING_MODE = 11
ADDR_VELOCITY_LIMIT = 44
ADDR_TORQUE_ENABLE = 64
ADDR_HARDWARE_ERROR = 70
ADDR_PROFILE_ACCELERATION = 108  # followed by Profile Velocity (112): one 8-byte sync-write sets both
ADDR_GOAL_POSITION = 116
ADDR_STATUS_BLOCK = 120  # Realtime Tick .. Present Position
LEN_STATUS_BLOCK = 16
EXTENDED_POSITION_MODE = 4
DRIVE_MODE_VELOCITY_PROFILE = 0  # bit2 = 0: velocity-based profile; bit0 = 0: normal direction

#: One unit of Profile/Present Velocity is 0.229 rpm; of Profile Acceleration 214.577 rev/min^2.
DPS_PER_VELOCITY_UNIT = 0.229 * 360.0 / 60.0
DPS2_PER_ACCELERATION_UNIT = 214.577 * 360.0 / 3600.0
#: Velocity Limit(44) we configure: about 600 deg/s, the XL330's no-load speed at 5 V.
VELOCITY_LIMIT_UNITS = 437
MAX_POSITION = 1_048_575  # extended position mode range (+-256 turns)

HARDWARE_ERROR_BITS = {
    0: "input voltage",
    2: "overheating",
    3: "motor encoder",
    4: "electrical shock",
    5: "overload",
}


def velocity_units(dps: float) -> int:
    """Profile Velocity register value for a joint speed in deg/s (at least 1: 0 means unlimited)."""
    return max(1, int(round(abs(dps) / DPS_PER_VELOCITY_UNIT)))


def acceleration_units(dps2: float) -> int:
    """Profile Acceleration register value for deg/s^2 (at least 1: 0 means unlimited)."""
    return max(1, int(round(abs(dps2) / DPS2_PER_ACCELERATION_UNIT)))


def describe_hardware_error(bits: int) -> str:
    names = [name for bit, name in HARDWARE_ERROR_BITS.items() if bits & (1 << bit)]
    return ", ".join(names) or f"unknown (0x{bits:02x})"


@dataclass(frozen=True)
class Status:
    """One sync-read of the three servos, arrays in the driver's joint order."""

    tick_ms: np.ndarray  #: Realtime Tick (ms, wraps at 32768)
    moving: np.ndarray  #: bool
    moving_status: np.ndarray
    pwm: np.ndarray
    current_ma: np.ndarray
    velocity: np.ndarray  #: velocity units (0.229 rpm), signed
    position: np.ndarray  #: steps, signed (extended position)
    error: np.ndarray  #: status packets' error byte


class _BlockingPort(dxl.PortHandler):
    """The SDK's port, but reads block briefly in select() instead of spinning, with a wider reply window."""

    def __init__(self, port_name: str, read_block_s: float, reply_margin_ms: float) -> None:
        super().__init__(port_name)
        self.read_block_s = read_block_s
        self.reply_margin_ms = reply_margin_ms

    def setupPort(self, cflag_baud):  # noqa: N802 (SDK name)
        """The SDK's setupPort, but the port is locked for this process (flock: a rig scan or a second
        session gets "could not exclusively lock" instead of talking into a running rig's bus), and a baud
        change keeps the open port (and its lock) instead of reopening it."""
        if self.is_open:
            self.ser.baudrate = self.baudrate
        else:
            self.ser = serial.Serial(
                port=self.port_name,
                baudrate=self.baudrate,
                bytesize=serial.EIGHTBITS,
                timeout=self.read_block_s,
                exclusive=True,
            )
            self.is_open = True
        self.ser.reset_input_buffer()
        self.tx_time_per_byte = (1000.0 / self.baudrate) * 10.0
        return True

    def setPacketTimeout(self, packet_length):  # noqa: N802 (SDK name)
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = self.tx_time_per_byte * packet_length + self.reply_margin_ms


class ServoBus:
    """The servos of the rig by joint name, in a fixed joint order (e.g. roll, pitch, yaw)."""

    def __init__(
        self,
        port: str,
        baud: int,
        ids: dict[str, int],
        retries: int = 5,
        reply_margin_ms: float = 80.0,
        read_block_s: float = 0.005,
    ) -> None:
        self.port_name = port
        self.baud = baud
        self.names = list(ids)
        self.ids = [int(i) for i in ids.values()]
        self.retries = retries
        self.reply_margin_ms = reply_margin_ms  #: the first try's; see _drain_if
        self._port = _BlockingPort(port, read_block_s, reply_margin_ms)
        self._ph = dxl.PacketHandler(2.0)
        self._goal_writer = dxl.GroupSyncWrite(self._port, self._ph, ADDR_GOAL_POSITION, 4)
        self._profile_writer = dxl.GroupSyncWrite(self._port, self._ph, ADDR_PROFILE_ACCELERATION, 8)

    # -- port -------------------------------------------------------------------------------------
    def open(self) -> None:
        if self._port.getCFlagBaud(self.baud) <= 0:
            raise RigError(f"baud rate {self.baud} is not one the Dynamixel SDK supports")
        self._port.baudrate = self.baud
        try:
            self._port.setupPort(self.baud)
        except (OSError, serial.SerialException) as exc:
            raise RigError(f"cannot open the servo bus {self.port_name}: {exc}") from exc

    def close(self) -> None:
        if self._port.is_open:
            try:
                self._port.closePort()
            except (OSError, termios.error, serial.SerialException):
                pass

    # -- identification ---------------------------------------------------------------------------
    def check(self) -> None:
        """Ping every joint's ID and insist on an XL330-M288-T; explain what answered otherwise."""
        missing = []
        for name, dxl_id in zip(self.names, self.ids, strict=True):
            model, result = self._ping(dxl_id)
            if result != dxl.COMM_SUCCESS:
                missing.append((name, dxl_id))
            elif model != MODEL_XL330_M288:
                raise RigError(
                    f"joint {name} (ID {dxl_id}): a servo of model {model} answered, expected {MODEL_XL330_M288} "
                    "(XL330-M288-T)"
                )
        if not missing:
            return
        present = self._ids_on_bus()
        where = f"on {self.port_name} at {self.baud} baud"
        if len(missing) == len(self.ids) and not present:
            raise RigError(self._silence_report())
        name, dxl_id = missing[0]
        raise RigError(
            f"joint {name}: no servo with ID {dxl_id} answered {where}; the bus has IDs {present}: "
            "wrong ID in the rig config?"
        )

    def _ids_on_bus(self) -> list[int]:
        """IDs that answer a broadcast ping (takes about 1.4 s at 57600 baud: only on the error path)."""
        found, _result = self._io(lambda: self._ph.broadcastPing(self._port))
        return sorted(found)

    def _ping(self, dxl_id: int) -> tuple[int, int]:
        result = dxl.COMM_RX_TIMEOUT
        for attempt in range(self.retries):
            self._drain_if(attempt, patient=False)
            model, result, _err = self._io(lambda: self._ph.ping(self._port, dxl_id))
            if result == dxl.COMM_SUCCESS:
                return model, result
        return 0, result

    def _silence_report(self) -> str:
        """Nobody answered: find out at which baud the servos talk, to say so."""
        found = None
        for baud in (b for b in (57600, 1_000_000, 115200, 2_000_000, 3_000_000, 4_000_000, 9600) if b != self.baud):
            self._port.setBaudRate(baud)
            _model, result, _err = self._io(lambda: self._ph.ping(self._port, self.ids[0]))
            if result == dxl.COMM_SUCCESS:
                found = baud
                break
        self._port.setBaudRate(self.baud)
        where = f"on {self.port_name} at {self.baud} baud"
        if found:
            return (
                f"no servo answered {where}, but ID {self.ids[0]} answers at {found} baud: wrong baud in the rig config"
            )
        return f"no servo answered {where} (IDs {self.ids}): wrong baud rate or port, or the servos have no power"

    # -- configuration ----------------------------------------------------------------------------
    def configure(self, profile_velocity: list[int], profile_acceleration: list[int]) -> None:
        """Torque off, no return delay, extended position mode, velocity-based profile, limits, profiles."""
        self.set_torque(False)
        for name, dxl_id in zip(self.names, self.ids, strict=True):
            self._write(name, dxl_id, ADDR_RETURN_DELAY, 1, 0)  # 500 us less per status packet: 50 Hz at 57600
            self._write(name, dxl_id, ADDR_OPERATING_MODE, 1, EXTENDED_POSITION_MODE)
            self._write(name, dxl_id, ADDR_DRIVE_MODE, 1, DRIVE_MODE_VELOCITY_PROFILE)
            self._write(name, dxl_id, ADDR_VELOCITY_LIMIT, 4, VELOCITY_LIMIT_UNITS)
        self.write_profiles(profile_velocity, profile_acceleration)

    def set_torque(self, on: bool) -> None:
        for name, dxl_id in zip(self.names, self.ids, strict=True):
            self._write(name, dxl_id, ADDR_TORQUE_ENABLE, 1, int(on))

    def hardware_error(self, index: int) -> int:
        """Hardware Error Status(70) of one joint."""
        name, dxl_id = self.names[index], self.ids[index]
        for attempt in range(self.retries):
            self._drain_if(attempt)
            value, result, _err = self._io(lambda: self._ph.read1ByteTxRx(self._port, dxl_id, ADDR_HARDWARE_ERROR))
            if result == dxl.COMM_SUCCESS:
                return int(value)
        raise RigError(f"joint {name} (ID {dxl_id}): no reply reading Hardware Error Status after {self.retries} tries")

    # -- motion -----------------------------------------------------------------------------------
    def write_goals(self, steps: list[int]) -> None:
        """All three goal positions in ONE sync-write packet (no reply: the next read tells)."""
        for name, value in zip(self.names, steps, strict=True):
            if abs(int(value)) > MAX_POSITION:
                raise RigError(f"joint {name}: goal {value} steps is outside the extended position range")
        self._sync_write(self._goal_writer, [[int(v)] for v in steps], "goal positions")

    def write_profiles(self, velocity: list[int], acceleration: list[int]) -> None:
        """Profile Acceleration and Profile Velocity of all three joints in one sync-write."""
        self._sync_write(
            self._profile_writer, [[int(a), int(v)] for a, v in zip(acceleration, velocity, strict=True)], "profiles"
        )

    def read_status(self, check_alert: bool = True) -> Status:
        """Sync-read of 120..135 from all three; lost packets are retried, an Alert raises HardwareError."""
        for attempt in range(self.retries):
            self._drain_if(attempt)
            rows, failed = self._sync_read_once()
            if failed is None:
                self._drain_if(attempt)  # late replies to the failed attempts must not answer the next request
                break
        else:
            raise RigError(
                f"joint {self.names[failed]} (ID {self.ids[failed]}): no status packet after {self.retries} tries "
                f"on {self.port_name}: servo unpowered or bus cable lost?"
            )
        errors = [err for _data, err in rows]
        for i, err in enumerate(errors):
            if check_alert and err & dxl.ERRBIT_ALERT:
                bits = self.hardware_error(i)
                raise HardwareError(
                    f"joint {self.names[i]} (ID {self.ids[i]}): hardware error: {describe_hardware_error(bits)}; "
                    "the servo switched its torque off"
                )
        block = [bytes(data) for data, _err in rows]

        def field(offset: int, size: int, signed: bool) -> np.ndarray:
            return np.array([int.from_bytes(b[offset : offset + size], "little", signed=signed) for b in block])

        return Status(
            tick_ms=field(0, 2, False),
            moving=field(2, 1, False).astype(bool),
            moving_status=field(3, 1, False),
            pwm=field(4, 2, True),
            current_ma=field(6, 2, True),
            velocity=field(8, 4, True),
            position=field(12, 4, True),
            error=np.array(errors),
        )

    def _sync_read_once(self) -> tuple[list[tuple[list[int], int]], int | None]:
        def transact():
            result = self._ph.syncReadTx(
                self._port, ADDR_STATUS_BLOCK, LEN_STATUS_BLOCK, self.ids, len(self.ids), False
            )
            if result != dxl.COMM_SUCCESS:
                return [], 0
            rows = []
            for i, dxl_id in enumerate(self.ids):
                data, result, err = self._ph.readRx(self._port, dxl_id, LEN_STATUS_BLOCK)
                if result != dxl.COMM_SUCCESS or len(data) != LEN_STATUS_BLOCK:
                    return rows, i
                rows.append((data, err))
            return rows, None

        return self._io(transact)

    # -- plumbing ---------------------------------------------------------------------------------
    def _write(self, name: str, dxl_id: int, addr: int, size: int, value: int) -> None:
        write = {1: self._ph.write1ByteTxRx, 2: self._ph.write2ByteTxRx, 4: self._ph.write4ByteTxRx}[size]
        for attempt in range(self.retries):
            self._drain_if(attempt)
            result, err = self._io(lambda: write(self._port, dxl_id, addr, value))
            if result == dxl.COMM_SUCCESS:
                if err & 0x7F:
                    raise RigError(
                        f"joint {name} (ID {dxl_id}): writing {value} to address {addr} refused: "
                        f"{self._ph.getRxPacketError(err)}"
                    )
                return
        raise RigError(f"joint {name} (ID {dxl_id}): no reply writing address {addr} after {self.retries} tries")

    def _sync_write(self, writer: dxl.GroupSyncWrite, values: list[list[int]], what: str) -> None:
        writer.clearParam()
        for dxl_id, words in zip(self.ids, values, strict=True):
            payload = b"".join(int(w).to_bytes(4, "little", signed=True) for w in words)
            writer.addParam(dxl_id, list(payload))
        result = self._io(writer.txPacket)
        if result != dxl.COMM_SUCCESS:
            raise RigError(f"sync-write of {what} failed on {self.port_name}: {self._ph.getTxRxResult(result)}")

    def _drain_if(self, attempt: int, patient: bool = True) -> None:
        """After a lost reply, let late packets arrive and drop them: the SDK would take them for the next answer.

        Each retry also waits twice as long for its reply as the one before (80 ms to 1.3 s, 2.5 s in all): a
        servo bus on a host short of CPU answers late (the bench's, under two busy loops, went silent for
        more than the 0.4 s five equal tries had), a lost packet not at all. Not ``patient``: a ping for an ID
        that may well be absent (opening the rig) keeps the first try's window."""
        if attempt:
            time.sleep(self._port.reply_margin_ms / 1000.0)
            self._io(self._port.clearPort)
        self._port.reply_margin_ms = self.reply_margin_ms * (2**attempt if patient else 1)

    def _io(self, transaction):
        """Run one SDK transaction; a vanished port becomes a RigError, an interrupted one frees the port."""
        self._port.is_using = False  # an earlier transaction interrupted by Ctrl-C leaves it set
        try:
            return transaction()
        except (OSError, termios.error, serial.SerialException) as exc:
            raise RigError(f"lost the servo bus {self.port_name}: {exc}") from exc
        finally:
            self._port.is_using = False


class BusProbe:
    """One serial port as a scan and the first-run setup see it: pings at any baud, ID and baud changes.

    Unlike :class:`ServoBus` it knows no joints; every reply window is short (``reply_margin_ms``) so
    that a silent port costs little, and a missing reply is an answer ("nobody there"), not an error.
    """

    def __init__(self, port: str, reply_margin_ms: float = 25.0, read_block_s: float = 0.002) -> None:
        self.port_name = port
        self._port = _BlockingPort(port, read_block_s, reply_margin_ms)
        self._ph = dxl.PacketHandler(2.0)

    def __enter__(self) -> BusProbe:
        self._port.baudrate = 57600
        try:
            self._port.setupPort(57600)
        except (OSError, serial.SerialException) as exc:
            raise RigError(f"cannot open {self.port_name}: {exc}") from exc
        return self

    def __exit__(self, *exc) -> None:
        try:
            self._port.closePort()
        except (OSError, termios.error, serial.SerialException):
            pass

    def set_baud(self, baud: int) -> None:
        if self._port.baudrate != baud:
            self._io(lambda: self._port.setBaudRate(baud))

    def ping(self, dxl_id: int, margin_ms: float | None = None) -> int | None:
        """Model number of the servo ``dxl_id`` at the present baud, or None if nothing answered."""
        saved = self._port.reply_margin_ms
        self._port.reply_margin_ms = saved if margin_ms is None else margin_ms
        try:
            model, result, _err = self._io(lambda: self._ph.ping(self._port, dxl_id))
        finally:
            self._port.reply_margin_ms = saved
        return int(model) if result == dxl.COMM_SUCCESS else None

    def broadcast_ping(self) -> dict[int, int]:
        """{ID: model} of every servo at the present baud (the SDK waits its whole window: 1.4 s at 57600)."""
        found, _result = self._io(lambda: self._ph.broadcastPing(self._port))
        return {int(i): int(v[0]) for i, v in found.items()}

    def torque_off(self, dxl_id: int) -> None:
        result, _err = self._io(lambda: self._ph.write1ByteTxRx(self._port, dxl_id, ADDR_TORQUE_ENABLE, 0))
        if result != dxl.COMM_SUCCESS:
            raise RigError(f"ID {dxl_id} on {self.port_name}: no reply switching the torque off")

    def write_id(self, dxl_id: int, new_id: int) -> None:
        """ID(7). Whether the status packet carries the old or the new ID is not documented, so none is
        awaited: the reply window passes, then the caller pings ``new_id`` to see that it took."""
        self._write_blind(dxl_id, ADDR_ID, new_id)

    def write_baud(self, dxl_id: int, baud: int) -> None:
        """Baud Rate(8) of one servo, which answers at the new rate from then on (its status packet may
        come at either rate: none is awaited)."""
        self._write_blind(dxl_id, ADDR_BAUD_RATE, BAUD_RATES.index(baud))

    def _write_blind(self, dxl_id: int, addr: int, value: int) -> None:
        self._io(lambda: self._ph.write1ByteTxOnly(self._port, dxl_id, addr, value))
        time.sleep((self._port.tx_time_per_byte * 11 + self._port.reply_margin_ms) / 1000.0)
        self._io(self._port.clearPort)  # the status packet, if any, must not answer the next request

    def _io(self, transaction):
        self._port.is_using = False
        try:
            return transaction()
        except (OSError, termios.error, serial.SerialException) as exc:
            raise RigError(f"lost the serial port {self.port_name}: {exc}") from exc
        finally:
            self._port.is_using = False
