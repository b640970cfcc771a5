"""Dynamixel Protocol 2.0 framing, as the servo sees it: parse instructions, build status packets.

Instruction: ``FF FF FD 00 | ID | LEN_L LEN_H | INST | params | CRC_L CRC_H`` with LEN = len(params) + 3.
Status:      ``FF FF FD 00 | ID | LEN_L LEN_H | 55 | ERR | params | CRC_L CRC_H`` with LEN = len(params) + 4.
The CRC-16 (poly 0x8005, init 0, not reflected) covers the stuffed bytes from the header to the last
parameter; inside INST+params every ``FF FF FD`` is sent as ``FF FF FD FD`` (ROBOTIS e-manual,
Protocol 2.0). ERR bits 0-6 are an error number (:class:`ErrorCode`), bit 7 is the Alert bit.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
MAX_ID = 252
#: Longest packet the servo accepts (the SDK's RXPACKET_MAX_LEN); longer LEN fields are garbage.
MAX_PACKET_LENGTH = 1024
ALERT = 0x80


class Instruction(enum.IntEnum):
    PING = 0x01
    READ = 0x02
    WRITE = 0x03
    REG_WRITE = 0x04
    ACTION = 0x05
    FACTORY_RESET = 0x06
    REBOOT = 0x08
    CLEAR = 0x10
    STATUS = 0x55
    SYNC_READ = 0x82
    SYNC_WRITE = 0x83
    FAST_SYNC_READ = 0x8A
    BULK_READ = 0x92
    BULK_WRITE = 0x93
    FAST_BULK_READ = 0x9A


class ErrorCode(enum.IntEnum):
    """Error numbers of the status packet's ERR byte (bits 0-6)."""

    NONE = 0
    RESULT_FAIL = 1
    INSTRUCTION = 2
    CRC = 3
    DATA_RANGE = 4
    DATA_LENGTH = 5
    DATA_LIMIT = 6
    ACCESS = 7


def _crc_table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return table


_CRC_TABLE = _crc_table()


def crc16(data: bytes, crc: int = 0) -> int:
    """CRC-16/BUYPASS (poly 0x8005, init 0, MSB first, no final XOR), as Protocol 2.0 uses."""
    for byte in data:
        crc = ((crc << 8) ^ _CRC_TABLE[((crc >> 8) ^ byte) & 0xFF]) & 0xFFFF
    return crc


def stuff(body: bytes) -> bytes:
    """Insert the stuffing byte: every ``FF FF FD`` in INST+params becomes ``FF FF FD FD``."""
    return body.replace(b"\xff\xff\xfd", b"\xff\xff\xfd\xfd")


def unstuff(body: bytes) -> bytes:
    """Remove the stuffing byte again (``FF FF FD FD`` -> ``FF FF FD``)."""
    return body.replace(b"\xff\xff\xfd\xfd", b"\xff\xff\xfd")


def _frame(dxl_id: int, body: bytes) -> bytes:
    body = stuff(body)
    head = HEADER + bytes([dxl_id]) + (len(body) + 2).to_bytes(2, "little")
    packet = head + body
    return packet + crc16(packet).to_bytes(2, "little")


def instruction_packet(dxl_id: int, instruction: int, params: bytes = b"") -> bytes:
    """An instruction packet as a host would send it (used by tests and tools)."""
    return _frame(dxl_id, bytes([instruction]) + params)


def status_packet(dxl_id: int, error: int, params: bytes = b"") -> bytes:
    """A status packet; ``error`` is the full ERR byte (error number | ALERT)."""
    return _frame(dxl_id, bytes([Instruction.STATUS, error & 0xFF]) + params)


def corrupt(packet: bytes) -> bytes:
    """The same packet with a wrong CRC, as a noisy wire would deliver it."""
    return packet[:-2] + bytes([packet[-2] ^ 0x5A, packet[-1]])


@dataclass(frozen=True)
class Packet:
    """One instruction packet found on the bus (params already unstuffed)."""

    dxl_id: int
    instruction: int
    params: bytes
    crc_ok: bool = True
    wire_length: int = 0  #: bytes it occupied on the wire, for the bus timing


class PacketReader:
    """Finds instruction packets in a byte stream, resynchronising on garbage.

    A packet whose bytes stop arriving is dropped after ``stale_s`` host seconds, like the servo's
    own receive timeout, so a stray header cannot swallow the packets that follow.
    """

    def __init__(self, stale_s: float = 0.1) -> None:
        self._buf = bytearray()
        self._since = 0.0
        self.stale_s = stale_s

    def feed(self, data: bytes, now: float) -> list[Packet]:
        if self._buf and now - self._since > self.stale_s:
            del self._buf[:1]  # give up on the stalled packet, rescan after its first byte
        if not self._buf:
            self._since = now
        self._buf += data
        packets = []
        while True:
            start = self._buf.find(HEADER)
            if start < 0:
                keep = next((k for k in (3, 2, 1) if self._buf.endswith(HEADER[:k])), 0)
                del self._buf[: len(self._buf) - keep]
                break
            del self._buf[:start]
            if len(self._buf) < 7:
                break
            length = int.from_bytes(self._buf[5:7], "little")
            if length < 3 or length > MAX_PACKET_LENGTH:
                del self._buf[:1]
                continue
            total = 7 + length
            if len(self._buf) < total:
                break
            raw = bytes(self._buf[:total])
            del self._buf[:total]
            self._since = now
            crc_ok = crc16(raw[:-2]) == int.from_bytes(raw[-2:], "little")
            body = unstuff(raw[7:-2])
            packets.append(Packet(raw[4], body[0], body[1:], crc_ok, total))
        return packets
