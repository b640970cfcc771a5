"""Protocol 2.0 framing against the ROBOTIS e-manual's example packets and the real dynamixel-sdk."""

from __future__ import annotations

import random

import pytest
from dynamixel_sdk import PacketHandler

from mavcal.sim.dxl_protocol import (
    ALERT,
    BROADCAST_ID,
    Instruction,
    PacketReader,
    corrupt,
    crc16,
    instruction_packet,
    status_packet,
    stuff,
    unstuff,
)

H = "FF FF FD 00 "

# (packet from the e-manual's Protocol 2.0 page, how we build it)
EMANUAL_PACKETS = [
    (H + "01 03 00 01 19 4E", lambda: instruction_packet(1, Instruction.PING)),
    (H + "01 07 00 55 00 06 04 26 65 5D", lambda: status_packet(1, 0, bytes([0x06, 0x04, 0x26]))),
    (H + "01 07 00 02 84 00 04 00 1D 15", lambda: instruction_packet(1, Instruction.READ, bytes.fromhex("84000400"))),
    (
        H + "01 09 00 03 74 00 00 02 00 00 CA 89",
        lambda: instruction_packet(1, Instruction.WRITE, bytes.fromhex("7400 00020000")),
    ),
    (
        H + "FE 11 00 83 74 00 04 00 01 96 00 00 00 02 AA 00 00 00 82 87",
        lambda: instruction_packet(
            BROADCAST_ID, Instruction.SYNC_WRITE, bytes.fromhex("74000400 0196000000 02AA000000")
        ),
    ),
]


@pytest.mark.parametrize("expected, build", EMANUAL_PACKETS)
def test_packets_match_the_emanual_byte_for_byte(expected, build):
    assert build() == bytes.fromhex(expected)


def test_crc_table_starts_as_documented():
    # CRC of a single byte b equals table[b] for init 0 (e-manual CRC table: 0x0000, 0x8005, 0x800F, ...)
    assert [crc16(bytes([b])) for b in range(6)] == [0x0000, 0x8005, 0x800F, 0x000A, 0x801B, 0x001E]


def test_crc_agrees_with_the_sdk_on_random_data():
    sdk = PacketHandler(2.0)
    rng = random.Random(7)
    for _ in range(200):
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 80)))
        assert crc16(data) == sdk.updateCRC(0, list(data), len(data))


def test_stuffing_round_trips_and_counts_in_length():
    body = bytes.fromhex("0374 00 FFFFFDFF FFFD")
    assert stuff(body) == bytes.fromhex("0374 00 FFFFFDFD FFFFFDFD")
    assert unstuff(stuff(body)) == body
    packet = instruction_packet(1, Instruction.WRITE, body[1:])
    assert int.from_bytes(packet[5:7], "little") == len(stuff(body)) + 2
    (parsed,) = PacketReader().feed(packet, 0.0)
    assert parsed.params == body[1:] and parsed.crc_ok


def test_status_carries_error_and_alert():
    packet = status_packet(3, 7 | ALERT, b"")
    assert packet[7] == 0x55 and packet[8] == 0x87


def test_reader_resyncs_on_garbage_and_split_input():
    a = instruction_packet(1, Instruction.PING)
    b = instruction_packet(2, Instruction.READ, bytes.fromhex("84000400"))
    stream = b"\x00\xff\x12\xff\xff" + a + b"\xfd\x00" + b
    reader = PacketReader()
    got = []
    for i in range(0, len(stream), 3):
        got += reader.feed(stream[i : i + 3], 0.0)
    assert [(p.dxl_id, p.instruction, p.crc_ok) for p in got] == [(1, 1, True), (2, 2, True)]


def test_reader_flags_a_bad_crc():
    (packet,) = PacketReader().feed(corrupt(instruction_packet(1, Instruction.PING)), 0.0)
    assert not packet.crc_ok and packet.dxl_id == 1


def test_reader_drops_a_stalled_packet():
    reader = PacketReader(stale_s=0.05)
    assert reader.feed(bytes.fromhex("FFFFFD00 01 FF00"), 0.0) == []  # claims 255 bytes, never sends them
    (packet,) = reader.feed(instruction_packet(1, Instruction.PING), 1.0)
    assert packet.instruction == Instruction.PING


def test_reader_skips_absurd_lengths():
    packets = PacketReader().feed(bytes.fromhex("FFFFFD00 01 FFFF") + instruction_packet(2, Instruction.PING), 0.0)
    assert [p.dxl_id for p in packets] == [2]
