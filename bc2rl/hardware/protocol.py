"""Dynamixel Protocol 2.0 packet codec, independent of any SDK.

Packet layout: ``FF FF FD 00 | ID | LEN_L LEN_H | INST | params... | CRC_L CRC_H`` where LEN counts the
(stuffed) instruction, parameters and CRC, and the CRC-16 (poly 0x8005, init 0, not reflected) covers every
byte before it, header included. Inside the instruction/parameter region every ``FF FF FD`` is followed by an
extra ``FD`` ("byte stuffing") so that the header never appears inside a packet.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
MAX_ID = 0xFC
STATUS = 0x55
# The SDK's TXPACKET_MAX_LEN / RXPACKET_MAX_LEN: no legitimate packet is longer.
MAX_PACKET_LEN = 1024
HARDWARE_ALERT = 0x80


class Instruction(IntEnum):
    PING = 0x01
    READ = 0x02
    WRITE = 0x03
    REG_WRITE = 0x04
    ACTION = 0x05
    FACTORY_RESET = 0x06
    REBOOT = 0x08
    CLEAR = 0x10
    SYNC_READ = 0x82
    SYNC_WRITE = 0x83
    FAST_SYNC_READ = 0x8A
    BULK_READ = 0x92
    BULK_WRITE = 0x93
    FAST_BULK_READ = 0x9A


class StatusError(IntEnum):
    """Low 7 bits of a status packet's error byte (bit 7 is :data:`HARDWARE_ALERT`)."""

    NONE = 0x00
    RESULT_FAIL = 0x01
    INSTRUCTION = 0x02
    CRC = 0x03
    DATA_RANGE = 0x04
    DATA_LENGTH = 0x05
    DATA_LIMIT = 0x06
    ACCESS = 0x07


def _crc_table() -> list[int]:
    table = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return table


_CRC_TABLE = _crc_table()


def crc16(data: bytes | bytearray, crc: int = 0) -> int:
    """CRC-16 of ``data`` as ROBOTIS's ``updateCRC`` computes it (``crc`` continues a running value)."""
    for byte in data:
        crc = ((crc << 8) ^ _CRC_TABLE[((crc >> 8) ^ byte) & 0xFF]) & 0xFFFF
    return crc


def stuff(region: bytes | bytearray) -> bytes:
    """Insert an ``FD`` after every ``FF FF FD`` of the instruction/parameter region."""
    out = bytearray()
    for i, byte in enumerate(region):
        out.append(byte)
        if byte == 0xFD and i >= 2 and region[i - 1] == 0xFF and region[i - 2] == 0xFF:
            out.append(0xFD)
    return bytes(out)


def unstuff(region: bytes | bytearray) -> bytes:
    """Inverse of :func:`stuff`: drop the ``FD`` that follows each ``FF FF FD``."""
    out = bytearray()
    i = 0
    while i < len(region):
        out.append(region[i])
        if region[i] == 0xFD and i >= 2 and region[i - 1] == 0xFF and region[i - 2] == 0xFF:
            if i + 1 < len(region) and region[i + 1] == 0xFD:
                i += 1
        i += 1
    return bytes(out)


def encode_packet(dxl_id: int, instruction: int, params: bytes | bytearray = b"") -> bytes:
    """A complete packet (header, stuffing, LEN and CRC) for any instruction byte, STATUS included."""
    if not 0 <= dxl_id <= 0xFE:
        raise ValueError(f"ID must be 0..254, got {dxl_id}")
    body = stuff(bytes([instruction]) + bytes(params))
    length = len(body) + 2
    if length + 7 > MAX_PACKET_LEN:
        raise ValueError(f"packet of {length + 7} bytes exceeds {MAX_PACKET_LEN}")
    packet = HEADER + bytes([dxl_id, length & 0xFF, length >> 8]) + body
    crc = crc16(packet)
    return packet + bytes([crc & 0xFF, crc >> 8])


def instruction_packet(dxl_id: int, instruction: int, params: bytes | bytearray = b"") -> bytes:
    """An instruction packet, as a controller sends it."""
    return encode_packet(dxl_id, instruction, params)


def status_packet(dxl_id: int, error: int, params: bytes | bytearray = b"") -> bytes:
    """A status packet (instruction 0x55): the error byte, then ``params``."""
    return encode_packet(dxl_id, STATUS, bytes([error & 0xFF]) + bytes(params))


@dataclass(frozen=True)
class InstructionPacket:
    """One parsed packet. ``params`` are unstuffed; ``crc_ok`` is False for a packet whose CRC failed."""

    id: int
    instruction: int
    params: bytes
    crc_ok: bool = True


@dataclass(frozen=True)
class StatusPacket:
    id: int
    error: int
    params: bytes


def parse_status(packet: InstructionPacket) -> StatusPacket:
    """Read a parsed STATUS packet's error byte and parameters."""
    if packet.instruction != STATUS or not packet.params:
        raise ValueError(f"not a status packet: {packet}")
    return StatusPacket(packet.id, packet.params[0], packet.params[1:])


class PacketParser:
    """Incremental parser: ``feed`` raw bytes, get the complete packets found so far.

    Bytes before a header are dropped. A packet with an impossible LEN is dropped by resyncing one byte
    further. A packet whose declared span contains another header (before its CRC) was cut short and is
    dropped in favour of the new header. A complete packet whose CRC fails is returned with
    ``crc_ok=False`` (its fields are then unreliable), and parsing resumes right after its header: a
    stuffed packet cannot contain a header, so nothing is lost or invented that way.
    """

    def __init__(self) -> None:
        self._buf = bytearray()

    def reset(self) -> None:
        """Forget any partial packet."""
        self._buf.clear()

    @property
    def pending(self) -> int:
        """Bytes held back waiting for the rest of a packet."""
        return len(self._buf)

    def feed(self, data: bytes | bytearray) -> list[InstructionPacket]:
        self._buf += data
        packets: list[InstructionPacket] = []
        buf = self._buf
        while True:
            start = buf.find(HEADER)
            if start < 0:
                # Keep a tail that may be the start of a header split across reads.
                keep = 0
                for n in (3, 2, 1):
                    if len(buf) >= n and buf.endswith(HEADER[:n]):
                        keep = n
                        break
                del buf[: len(buf) - keep]
                break
            del buf[:start]
            if len(buf) < 7:
                break
            length = buf[5] | (buf[6] << 8)
            if length < 3 or length + 7 > MAX_PACKET_LEN:
                del buf[:1]
                continue
            end = 7 + length
            # A new header before this packet's CRC means this packet was truncated.
            cut = buf.find(HEADER, 4, min(end - 2, len(buf)))
            if cut >= 0:
                del buf[:cut]
                continue
            if len(buf) < end:
                break
            crc = buf[end - 2] | (buf[end - 1] << 8)
            if crc16(buf[: end - 2]) != crc:
                packets.append(InstructionPacket(buf[4], buf[7], bytes(buf[8 : end - 2]), crc_ok=False))
                del buf[:4]
                continue
            body = unstuff(buf[7 : end - 2])
            packets.append(InstructionPacket(buf[4], body[0], body[1:]))
            del buf[:end]
        return packets
