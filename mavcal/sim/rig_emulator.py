"""Three XL330-M288-T servos on one Protocol 2.0 bus behind a pseudo-terminal, as a real rig is wired.

IDs 1 = yaw (base), 2 = pitch (first ring), 3 = roll (plate), factory 57600 baud. The bus thread blocks
in select() and answers PING (unicast and broadcast), READ, WRITE, REG_WRITE, ACTION, FACTORY_RESET,
REBOOT, CLEAR, SYNC_READ, SYNC_WRITE, BULK_READ, BULK_WRITE, FAST_SYNC_READ and FAST_BULK_READ, with
the Status Return Level and Return Delay Time rules of the e-manual. Like a wire, a servo whose Baud
Rate(8) differs from the port's termios speed hears nothing, and (``wire_timing``) a reply arrives only
after the bytes would have crossed the wire: ``bytes * 10 / baud`` for the request and each reply plus
the Return Delay Time, in simulated seconds (a bench run k times faster than real time has a bus k times
faster in host time, as the servos' clock sees it). Status packets can be dropped or corrupted with the truth's
probabilities, all the time or inside its fault window of simulated time.
"""

from __future__ import annotations

import math
import os
import select
import termios
import threading
import time
import tty
from collections import deque

import numpy as np

from mavcal.sim.clock import SimClock
from mavcal.sim.dxl_protocol import (
    ALERT,
    BROADCAST_ID,
    HEADER,
    ErrorCode,
    Instruction,
    Packet,
    PacketReader,
    corrupt,
    crc16,
    status_packet,
)
from mavcal.sim.plate import Plate, joint_steps
from mavcal.sim.rig_truth import RigTruth
from mavcal.sim.xl330 import STEPS_PER_REV, XL330, ServoPhysics

_CLEAR_KEY = bytes([0x01, 0x44, 0x58, 0x4C, 0x22])
_SPEEDS = {
    getattr(termios, f"B{n}"): n
    for n in (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000, 921600, 1000000)
    + (2000000, 3000000, 4000000)
    if hasattr(termios, f"B{n}")
}


def _steps(deg: float) -> float:
    return deg / 360.0 * STEPS_PER_REV


def _u16(b: bytes, i: int) -> int:
    return int.from_bytes(b[i : i + 2], "little")


class RigEmulator:
    def __init__(self, clock: SimClock, truth: RigTruth, serial_link: str | None = None) -> None:
        self._clock = clock
        self.truth = truth
        t = clock.now()
        self.servos = tuple(
            XL330(
                j.id,
                ServoPhysics(
                    initial_steps=joint_steps(j, math.radians(j.initial_deg)),
                    nonlinearity_steps=_steps(j.encoder_nonlinearity_deg),
                    nonlinearity_phase=j.encoder_nonlinearity_phase_rad,
                    backlash_steps=_steps(j.backlash_deg),
                    overload_at=j.overload_at_s,
                ),
                t,
            )
            for j in truth.joints
        )
        self.plate = Plate(truth, self.servos)
        self._rng = np.random.default_rng(truth.fault_seed)
        self._master, self._slave = os.openpty()
        tty.setraw(self._master)
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self._link = serial_link
        self.serial_path = os.ttyname(self._slave)
        if serial_link:
            if os.path.islink(serial_link):
                os.unlink(serial_link)
            os.symlink(self.serial_path, serial_link)
            self.serial_path = serial_link
        self._wake_r, self._wake_w = os.pipe()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="rig-emulator", daemon=True)
        self._outbox: deque[tuple[float, bytes]] = deque()
        self._bus_free = 0.0

    # -- lifecycle
    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        """Stop the bus thread, close the pty and remove the symlink; calling it twice is harmless."""
        if self._stop.is_set():
            return
        self._stop.set()
        os.write(self._wake_w, b"x")
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        for fd in (self._master, self._slave, self._wake_r, self._wake_w):
            os.close(fd)
        if self._link and os.path.islink(self._link):
            os.unlink(self._link)

    # -- the bus loop
    def _serve(self) -> None:
        reader = PacketReader()
        while not self._stop.is_set():
            timeout = max(0.0, self._outbox[0][0] - time.monotonic()) if self._outbox else None
            ready, _, _ = select.select([self._master, self._wake_r], [], [], timeout)
            self._flush(time.monotonic())
            if self._master not in ready:
                continue
            try:
                data = os.read(self._master, 4096)
            except (BlockingIOError, OSError):
                continue
            now = time.monotonic()
            for packet in reader.feed(data, now):
                self._handle(packet, now)
            self._flush(time.monotonic())

    def _flush(self, now: float) -> None:
        while self._outbox and self._outbox[0][0] <= now:
            try:
                os.write(self._master, self._outbox.popleft()[1])
            except (BlockingIOError, OSError):
                pass  # nobody reads the port: the bytes are lost, as on a wire

    def _port_baud(self) -> int:
        return _SPEEDS.get(termios.tcgetattr(self._slave)[5], 0)

    def _handle(self, packet: Packet, now: float) -> None:
        baud = self._port_baud()
        listening = [s for s in self.servos if not self.truth.baud_check or s.baud == baud]
        # the wire's time is simulated time: at a speed-up of k the bytes cross k times faster in host time
        byte_time = 10.0 / baud / self._clock.speedup if self.truth.wire_timing and baud else 0.0
        t_wire = max(now, self._bus_free) + packet.wire_length * byte_time
        p_drop, p_bad = self._status_fault_chances()
        out = []
        for servo, reply in self._execute(packet, listening):
            t_wire += (servo.return_delay_s / self._clock.speedup) * (byte_time > 0) + len(reply) * byte_time
            draw = self._rng.random() if p_drop or p_bad else 1.0
            if draw < p_drop:
                continue
            out.append(corrupt(reply) if draw < p_drop + p_bad else reply)
        if out:  # one write when the last reply is through: fewer wake-ups, same end time
            self._outbox.append((t_wire, b"".join(out)))
        self._bus_free = t_wire

    def _status_fault_chances(self) -> tuple[float, float]:
        """(drop, corrupt) probabilities of a status packet now: the truth's, inside its fault window if it has one."""
        window = self.truth.status_fault_window
        if window and not window[0] <= self._clock.now() <= window[1]:
            return 0.0, 0.0
        return self.truth.status_drop_probability, self.truth.status_corrupt_probability

    def _execute(self, packet: Packet, servos: list[XL330]) -> list[tuple[XL330, bytes]]:
        """Run one instruction on the servos that hear it; the status packets to send, in bus order."""
        t = self._clock.now()
        by_id = {s.dxl_id: s for s in servos}
        inst, params, target = packet.instruction, packet.params, packet.dxl_id
        if not packet.crc_ok:
            servo = by_id.get(target)
            return [(servo, self._status(servo, ErrorCode.CRC))] if servo else []
        if inst == Instruction.PING:
            chosen = sorted(servos, key=lambda s: s.dxl_id) if target == BROADCAST_ID else [by_id.get(target)]
            return [(s, self._status(s, ErrorCode.NONE, s.ping(t))) for s in chosen if s]
        if inst in (Instruction.SYNC_READ, Instruction.BULK_READ):
            return self._group_read(inst, params, by_id, t)
        if inst in (Instruction.FAST_SYNC_READ, Instruction.FAST_BULK_READ):
            return self._fast_read(inst, params, by_id, t)
        if inst in (Instruction.SYNC_WRITE, Instruction.BULK_WRITE):
            self._group_write(inst, params, by_id, t)
            return []
        recipients = list(servos) if target == BROADCAST_ID else [by_id[target]] if target in by_id else []
        replies = []
        for servo in recipients:
            # the status goes out under the ID and Status Return Level the instruction found
            dxl_id, level = servo.dxl_id, servo.status_return_level
            error, data = self._single(servo, inst, params, t)
            if target != BROADCAST_ID and (level == 2 or (level == 1 and inst == Instruction.READ)):
                replies.append((servo, self._status(servo, error, data, dxl_id)))
            if error != ErrorCode.NONE:
                continue
            # REBOOT and FACTORY_RESET act after their status packet was built; a broadcast
            # reset-everything (0xFF) is ignored, as on firmware 42 and later.
            if inst == Instruction.REBOOT:
                servo.reboot(t)
            elif inst == Instruction.FACTORY_RESET and not (target == BROADCAST_ID and params[0] == 0xFF):
                servo.factory_reset(params[0], t)
        return replies

    @staticmethod
    def _single(servo: XL330, inst: int, params: bytes, t: float) -> tuple[ErrorCode, bytes]:
        if inst == Instruction.READ:
            if len(params) != 4:
                return ErrorCode.INSTRUCTION, b""
            return servo.read(_u16(params, 0), _u16(params, 2), t)
        if inst in (Instruction.WRITE, Instruction.REG_WRITE):
            if len(params) < 3:
                return ErrorCode.INSTRUCTION, b""
            op = servo.write if inst == Instruction.WRITE else servo.reg_write
            return op(_u16(params, 0), params[2:], t), b""
        if inst == Instruction.ACTION:
            return servo.action(t), b""
        if inst == Instruction.REBOOT:
            return ErrorCode.NONE, b""
        if inst == Instruction.FACTORY_RESET:
            ok = len(params) == 1 and params[0] in (0x01, 0x02, 0xFF)
            return (ErrorCode.NONE if ok else ErrorCode.DATA_RANGE), b""
        if inst == Instruction.CLEAR:
            if params != _CLEAR_KEY:
                return ErrorCode.DATA_RANGE, b""
            return servo.clear_multi_turn(t), b""
        return ErrorCode.INSTRUCTION, b""

    @staticmethod
    def _read_requests(inst: int, params: bytes) -> list[tuple[int, int, int]]:
        """(id, address, length) of each servo a sync or bulk read asks, in bus order."""
        if inst in (Instruction.SYNC_READ, Instruction.FAST_SYNC_READ):
            if len(params) < 5:
                return []
            addr, length = _u16(params, 0), _u16(params, 2)
            return [(i, addr, length) for i in params[4:]]
        if len(params) % 5:
            return []
        return [(params[k], _u16(params, k + 1), _u16(params, k + 3)) for k in range(0, len(params), 5)]

    def _group_read(self, inst: int, params: bytes, by_id: dict[int, XL330], t: float) -> list[tuple[XL330, bytes]]:
        replies = []
        for dxl_id, addr, length in self._read_requests(inst, params):
            servo = by_id.get(dxl_id)
            if servo is None:
                break  # the next servo waits for this one's status, which never comes
            if servo.status_return_level >= 1:
                error, data = servo.read(addr, length, t)
                replies.append((servo, self._status(servo, error, data)))
        return replies

    def _fast_read(self, inst: int, params: bytes, by_id: dict[int, XL330], t: float) -> list[tuple[XL330, bytes]]:
        """One status packet from ID 0xFE: ``55 [ERR ID DATA CRC]...``, each CRC running over the packet so
        far, so the last one is the packet's own CRC (the layout the SDK's fastSyncRead parses)."""
        requests = self._read_requests(inst, params)
        servos = [by_id.get(dxl_id) for dxl_id, _, _ in requests]
        if not requests or None in servos:
            return []  # the chain breaks at a missing servo: the host times out
        length = 1 + sum(n + 4 for _, _, n in requests)
        packet = bytearray(HEADER + bytes([BROADCAST_ID]) + length.to_bytes(2, "little") + bytes([Instruction.STATUS]))
        for servo, (dxl_id, addr, n) in zip(servos, requests, strict=True):
            error, data = servo.read(addr, n, t)
            packet += bytes([int(error) | (ALERT if servo.alert else 0), dxl_id]) + data.ljust(n, b"\0")
            packet += crc16(packet).to_bytes(2, "little")
        return [(servos[-1], bytes(packet))]

    @staticmethod
    def _group_write(inst: int, params: bytes, by_id: dict[int, XL330], t: float) -> None:
        if inst == Instruction.SYNC_WRITE:
            if len(params) < 4:
                return
            addr, length = _u16(params, 0), _u16(params, 2)
            step = 1 + length
            for k in range(4, len(params) - step + 1, step):
                if servo := by_id.get(params[k]):
                    servo.write(addr, params[k + 1 : k + step], t)
            return
        k = 0
        while k + 5 <= len(params):
            dxl_id, addr, length = params[k], _u16(params, k + 1), _u16(params, k + 3)
            if servo := by_id.get(dxl_id):
                servo.write(addr, params[k + 5 : k + 5 + length], t)
            k += 5 + length

    @staticmethod
    def _status(servo: XL330, error: ErrorCode, data: bytes = b"", dxl_id: int | None = None) -> bytes:
        dxl_id = servo.dxl_id if dxl_id is None else dxl_id
        return status_packet(dxl_id, int(error) | (ALERT if servo.alert else 0), data)
