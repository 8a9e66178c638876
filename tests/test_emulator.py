"""The emulated Dynamixel bus, driven through the real dynamixel-sdk and LeRobot's DynamixelMotorsBus."""

import os
import time

import dynamixel_sdk as dxl
import pytest

from bc2rl.hardware.emulator import EmulatedServo, ServoBusEmulator
from bc2rl.hardware.protocol import (
    Instruction,
    PacketParser,
    StatusError,
    StatusPacket,
    crc16,
    instruction_packet,
    parse_status,
    status_packet,
    stuff,
    unstuff,
)

IDS = [11, 12, 13, 14, 15]
PRESENT_POSITION, GOAL_POSITION, TORQUE_ENABLE = 132, 116, 64


@pytest.fixture
def bus():
    with ServoBusEmulator(IDS) as emulator:
        yield emulator


@pytest.fixture
def sdk(bus):
    port = dxl.PortHandler(bus.port)
    assert port.openPort()
    yield port, dxl.PacketHandler(2.0)
    port.closePort()


def test_codec_matches_the_manuals_examples_and_resyncs():
    # The Protocol 2.0 e-manual's PING of ID 1 and its answer (model 1030, firmware 38).
    assert instruction_packet(1, Instruction.PING).hex() == "fffffd0001030001194e"
    assert status_packet(1, 0, bytes([0x06, 0x04, 0x26])).hex() == "fffffd000107005500060426655d"
    assert crc16(b"123456789") == 0xFEE8  # CRC-16/BUYPASS, the same polynomial and init

    assert stuff(b"\x03\xff\xff\xfd\x00") == b"\x03\xff\xff\xfd\xfd\x00"
    assert unstuff(stuff(b"\xff\xff\xfd\xfd\xff\xff\xfd")) == b"\xff\xff\xfd\xfd\xff\xff\xfd"

    write = instruction_packet(7, Instruction.WRITE, b"\x74\x00\xff\xff\xfd\x00")
    parser = PacketParser()
    # Garbage, a truncated packet, then a good one split across two reads.
    assert parser.feed(b"\x00\xff\x12" + write[:9] + write[:5]) == []
    (packet,) = parser.feed(write[5:])
    assert (packet.id, packet.instruction, packet.params, packet.crc_ok) == (7, 3, b"\x74\x00\xff\xff\xfd\x00", True)
    assert parser.pending == 0

    bad = bytearray(write)
    bad[-1] ^= 0xFF
    (corrupt, good) = parser.feed(bytes(bad) + write)
    assert not corrupt.crc_ok and good.crc_ok and good.params == packet.params
    assert parse_status(parser.feed(status_packet(3, 0x87, b"\x01"))[0]).error == 0x87


def test_sync_and_bulk_instructions_answer_as_in_the_manual():
    # The e-manual's Sync Read / Sync Write / Bulk Read examples, byte for byte.
    with ServoBusEmulator([EmulatedServo(1, position=166), EmulatedServo(2, position=2079)]) as emulator:
        emulator[1].set("Present_Input_Voltage", 119)
        emulator[2].set("Present_Temperature", 36)
        for servo in emulator.servos.values():
            servo.set("Return_Delay_Time", 0)

        def answers(hex_packet):
            (packet,) = PacketParser().feed(bytes.fromhex(hex_packet))
            with emulator.lock:
                return [reply.hex() for _, reply in emulator.handle(packet, 1_000_000)]

        assert answers("fffffd00 fe 0900 82 8400 0400 01 02 cefa") == [
            "fffffd000108005500a60000008cc0",
            "fffffd0002080055001f080000babe",
        ]
        assert answers("fffffd00 fe 1100 83 7400 0400 0196000000 02aa000000 8287") == []
        assert [s.get("Goal_Position") for s in emulator.servos.values()] == [150, 170]
        assert answers("fffffd00 fe 0d00 92 0190000200 0292000100 1a05") == [
            "fffffd0001060055007700c369",
            "fffffd000205005500248ba9",
        ]
        (status,) = PacketParser().feed(bytes.fromhex(answers(instruction_packet(2, Instruction.PING).hex())[0]))
        assert parse_status(status) == StatusPacket(2, 0, bytes([0xFC, 0x03, 52]))
        # At another line speed nobody hears anything.
        with emulator.lock:
            (packet,) = PacketParser().feed(instruction_packet(1, Instruction.PING))
            assert emulator.handle(packet, 57_600) == []


def test_ping_and_reads_writes_of_1_2_4_bytes(bus, sdk):
    port, ph = sdk
    assert ph.ping(port, 11) == (1020, dxl.COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 11, 6) == (52, dxl.COMM_SUCCESS, 0)  # firmware version
    assert ph.ping(port, 20)[1] == dxl.COMM_RX_TIMEOUT

    assert ph.write1ByteTxRx(port, 12, 65, 1) == (dxl.COMM_SUCCESS, 0)  # LED
    assert ph.write2ByteTxRx(port, 12, 102, 321) == (dxl.COMM_SUCCESS, 0)  # Goal_Current
    assert ph.write4ByteTxRx(port, 12, GOAL_POSITION, 3000) == (dxl.COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 12, 65) == (1, dxl.COMM_SUCCESS, 0)
    assert ph.read2ByteTxRx(port, 12, 102) == (321, dxl.COMM_SUCCESS, 0)
    assert ph.read4ByteTxRx(port, 12, GOAL_POSITION) == (3000, dxl.COMM_SUCCESS, 0)
    assert bus[12].get("Goal_Current") == 321

    # Torque off: the servo stays where it was; torque on: the instant plant puts it at its goal.
    assert ph.read4ByteTxRx(port, 12, PRESENT_POSITION)[0] == 2048
    assert ph.write1ByteTxRx(port, 12, TORQUE_ENABLE, 1) == (dxl.COMM_SUCCESS, 0)
    assert ph.read4ByteTxRx(port, 12, PRESENT_POSITION)[0] == 3000
    assert ph.read1ByteTxRx(port, 12, 122)[0] == 0  # Moving


def test_group_sync_read_and_write(bus, sdk):
    port, ph = sdk
    writer = dxl.GroupSyncWrite(port, ph, GOAL_POSITION, 4)
    for i, dxl_id in enumerate(IDS):
        assert writer.addParam(dxl_id, list((1000 + 100 * i).to_bytes(4, "little")))
    assert writer.txPacket() == dxl.COMM_SUCCESS
    torque = dxl.GroupSyncWrite(port, ph, TORQUE_ENABLE, 1)
    for dxl_id in IDS:
        torque.addParam(dxl_id, [1])
    assert torque.txPacket() == dxl.COMM_SUCCESS

    reader = dxl.GroupSyncRead(port, ph, PRESENT_POSITION, 4)
    for dxl_id in IDS:
        assert reader.addParam(dxl_id)
    assert reader.txRxPacket() == dxl.COMM_SUCCESS
    assert [reader.getData(i, PRESENT_POSITION, 4) for i in IDS] == [1000, 1100, 1200, 1300, 1400]
    assert all(bus[i].torque_enabled for i in IDS)

    bus.remove(13)
    assert reader.txRxPacket() == dxl.COMM_RX_TIMEOUT


def test_broadcast_ping_answers_in_id_order(bus, sdk):
    port, ph = sdk
    bus.add(EmulatedServo(3, model_number=1060, firmware=46))
    data, comm = ph.broadcastPing(port)
    assert comm == dxl.COMM_SUCCESS
    assert list(data) == [3, *IDS]
    assert data[3] == [1060, 46] and data[11] == [1020, 52]


def test_access_rules_and_error_codes(bus, sdk):
    port, ph = sdk
    assert ph.write1ByteTxRx(port, 11, TORQUE_ENABLE, 1) == (dxl.COMM_SUCCESS, 0)
    # EEPROM is locked while torque is on: access error, nothing written.
    assert ph.write1ByteTxRx(port, 11, 9, 0) == (dxl.COMM_SUCCESS, StatusError.ACCESS)
    assert "not available" in ph.getRxPacketError(StatusError.ACCESS)
    assert bus[11].get("Return_Delay_Time") == 250
    assert ph.write1ByteTxRx(port, 11, TORQUE_ENABLE, 0) == (dxl.COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 11, 9, 0) == (dxl.COMM_SUCCESS, 0)
    assert bus[11].get("Return_Delay_Time") == 0

    assert ph.write4ByteTxRx(port, 11, PRESENT_POSITION, 5)[1] == StatusError.ACCESS  # read-only
    assert ph.write2ByteTxRx(port, 11, GOAL_POSITION, 5)[1] == StatusError.DATA_LENGTH  # half a register
    assert ph.write4ByteTxRx(port, 11, GOAL_POSITION, 4096)[1] == StatusError.DATA_LIMIT  # > Max_Position_Limit
    assert ph.write1ByteTxRx(port, 11, 7, 253)[1] == StatusError.DATA_RANGE  # ID
    assert ph.readTxRx(port, 11, 690, 20)[2] == StatusError.DATA_RANGE  # beyond the table
    assert ph.readTxRx(port, 11, PRESENT_POSITION, 0)[2] == StatusError.DATA_LENGTH
    assert bus[11].get("Goal_Position") == 2048


def test_hardware_error_raises_the_alert_bit_and_drops_torque(bus, sdk):
    port, ph = sdk
    assert ph.write1ByteTxRx(port, 14, TORQUE_ENABLE, 1) == (dxl.COMM_SUCCESS, 0)
    bus[14].set_hardware_error(0x20)  # overload
    value, comm, error = ph.read1ByteTxRx(port, 14, 70)
    assert (value, comm, error) == (0x20, dxl.COMM_SUCCESS, 0x80)
    assert "Hardware error" in ph.getRxPacketError(error)
    assert ph.read1ByteTxRx(port, 14, TORQUE_ENABLE)[0] == 0
    assert ph.write1ByteTxRx(port, 14, TORQUE_ENABLE, 1)[1] == 0x80 | StatusError.RESULT_FAIL
    assert ph.ping(port, 15)[2] == 0  # only the faulty servo alerts

    assert ph.reboot(port, 14) == (dxl.COMM_SUCCESS, 0x80)  # answered before rebooting
    assert ph.read1ByteTxRx(port, 14, 70) == (0, dxl.COMM_SUCCESS, 0)


def test_silent_servo_and_wrong_baud_rate_get_no_answer(bus, sdk):
    port, ph = sdk
    bus[13].silent = True
    assert ph.ping(port, 13)[1] == dxl.COMM_RX_TIMEOUT
    assert ph.ping(port, 12)[1] == dxl.COMM_SUCCESS
    bus[13].silent = False

    assert port.setBaudRate(57_600)
    assert bus.line_baudrate == 57_600
    assert ph.ping(port, 11)[1] == dxl.COMM_RX_TIMEOUT
    assert port.setBaudRate(1_000_000)
    # Baud Rate 1 = 57600 bps: the answer still goes out at the old speed, then the servo moves.
    assert ph.write1ByteTxRx(port, 11, 8, 1) == (dxl.COMM_SUCCESS, 0)
    assert ph.ping(port, 11)[1] == dxl.COMM_RX_TIMEOUT
    assert port.setBaudRate(57_600)
    assert ph.ping(port, 11)[:2] == (1020, dxl.COMM_SUCCESS)
    assert ph.ping(port, 12)[1] == dxl.COMM_RX_TIMEOUT


def test_id_change_moves_the_servo(bus, sdk):
    port, ph = sdk
    assert ph.write1ByteTxRx(port, 15, 7, 42) == (dxl.COMM_SUCCESS, 0)
    assert ph.ping(port, 15)[1] == dxl.COMM_RX_TIMEOUT
    assert ph.ping(port, 42)[:2] == (1020, dxl.COMM_SUCCESS)
    assert sorted(bus.servos) == [11, 12, 13, 14, 42]


def test_byte_stuffed_payload_round_trips(bus, sdk):
    port, ph = sdk
    value = 0xFFFDFFFF  # bytes FF FF FD FF: stuffed both ways
    assert b"\xff\xff\xfd\xfd" in instruction_packet(11, Instruction.WRITE, b"\x14\x00" + value.to_bytes(4, "little"))
    assert ph.write4ByteTxRx(port, 11, 20, value) == (dxl.COMM_SUCCESS, 0)  # Homing_Offset
    assert bus[11].get("Homing_Offset") == value - (1 << 32)
    assert ph.read4ByteTxRx(port, 11, 20) == (value, dxl.COMM_SUCCESS, 0)


def test_corrupted_crc_gets_a_crc_error_and_the_bus_recovers(bus, sdk):
    port, ph = sdk
    packet = bytearray(instruction_packet(11, Instruction.READ, bytes([PRESENT_POSITION, 0, 4, 0])))
    packet[-2] ^= 0x5A
    port.writePort(bytes(packet))
    port.setPacketTimeout(15)
    status, comm = ph.rxPacket(port, False)
    assert comm == dxl.COMM_SUCCESS
    assert (status[4], status[8], len(status)) == (11, StatusError.CRC, 11)  # no data

    packet[4] = 0xFE  # corrupted broadcast: nobody answers
    port.writePort(bytes(packet))
    port.setPacketTimeout(15)
    assert ph.rxPacket(port, False)[1] == dxl.COMM_RX_TIMEOUT
    assert ph.read4ByteTxRx(port, 11, PRESENT_POSITION) == (2048, dxl.COMM_SUCCESS, 0)


def test_response_delay_answers_late_within_the_sdk_timeout(sdk, bus):
    port, ph = sdk
    bus.response_delay = 0.030
    port.setPacketTimeout(11)
    assert 0.030 < port.packet_timeout / 1000 < 0.035  # the SDK's window for a PING at 1 Mbps

    # A loaded machine can wake the emulator's thread late, so allow a few tries, each from a clean line.
    results = []
    for _ in range(5):
        start = time.monotonic()
        model, comm, _ = ph.ping(port, 11)
        results.append((comm, time.monotonic() - start))
        if comm == dxl.COMM_SUCCESS:
            break
        time.sleep(0.03)
        port.ser.reset_input_buffer()
    comm, elapsed = results[-1]
    assert comm == dxl.COMM_SUCCESS and elapsed >= 0.030, results

    bus.response_delay = 0.040  # past the window: a timeout, whatever the load
    assert ph.ping(port, 11)[1] == dxl.COMM_RX_TIMEOUT


def test_plant_hooks_see_writes_and_fill_present_registers(bus, sdk):
    port, ph = sdk

    class Plant:
        def __init__(self):
            self.writes, self.reads = [], []

        def on_write(self, servo, address, data):
            self.writes.append((servo.id, address, bytes(data)))

        def before_read(self, servos):
            self.reads.append([s.id for s in servos])
            for servo in servos:
                servo.set("Present_Position", -servo.id)
                servo.set("Present_Current", -7)

    bus.plant = plant = Plant()
    assert ph.write4ByteTxRx(port, 12, GOAL_POSITION, 1500) == (dxl.COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 12, 9, 255)[1] == StatusError.DATA_RANGE  # refused: not reported
    assert plant.writes == [(12, GOAL_POSITION, (1500).to_bytes(4, "little"))]

    reader = dxl.GroupSyncRead(port, ph, PRESENT_POSITION, 4)
    for dxl_id in (14, 11):
        reader.addParam(dxl_id)
    assert reader.txRxPacket() == dxl.COMM_SUCCESS
    assert plant.reads == [[14, 11]]
    assert reader.getData(14, PRESENT_POSITION, 4) == (-14) & 0xFFFFFFFF
    assert bus[11].get("Present_Position") == -11 and bus[11].get("Present_Current") == -7


def test_symlink_is_made_refused_and_removed(tmp_path):
    link = tmp_path / "omx"
    with ServoBusEmulator([11], link=link) as bus:
        assert bus.port == str(link) and os.readlink(link) == bus.slave_name
        port = dxl.PortHandler(bus.port)
        assert port.openPort()
        assert dxl.PacketHandler(2.0).ping(port, 11)[1] == dxl.COMM_SUCCESS
        port.closePort()
    assert not os.path.lexists(link)

    link.write_text("not a link")
    with pytest.raises(ValueError, match="not a symlink"):
        ServoBusEmulator([11], link=link)
    os.remove(link)
    os.symlink(tmp_path, link)
    with pytest.raises(ValueError, match="not to an emulator's pty"):
        ServoBusEmulator([11], link=link)


def test_lerobot_dynamixel_motors_bus(bus):
    from lerobot.motors import Motor, MotorNormMode
    from lerobot.motors.dynamixel import DynamixelMotorsBus

    names = ["joint1", "joint2", "joint3", "joint4", "gripper"]
    motors = {name: Motor(i, "xm430-w350", MotorNormMode.DEGREES) for name, i in zip(names, IDS)}
    robot = DynamixelMotorsBus(bus.port, motors)
    robot.connect()  # pings every ID and checks the model numbers
    try:
        robot.configure_motors()
        assert all(bus[i].get("Return_Delay_Time") == 0 for i in IDS)
        assert robot.sync_read("Present_Position", normalize=False) == dict.fromkeys(names, 2048)
        robot.enable_torque()
        goals = {name: 1800 + 50 * k for k, name in enumerate(names)}
        robot.sync_write("Goal_Position", goals, normalize=False)
        assert robot.sync_read("Present_Position", normalize=False) == goals
        assert robot.read("Torque_Enable", "gripper", normalize=False) == 1
    finally:
        robot.disconnect(disable_torque=True)
    assert not any(bus[i].torque_enabled for i in IDS)
    assert [bus[i].get("Goal_Position") for i in IDS] == list(goals.values())


def test_lerobot_handshake_fails_on_a_missing_servo(bus):
    from lerobot.motors import Motor, MotorNormMode
    from lerobot.motors.dynamixel import DynamixelMotorsBus

    bus.remove(15)
    motors = {f"m{i}": Motor(i, "xm430-w350", MotorNormMode.DEGREES) for i in IDS}
    robot = DynamixelMotorsBus(bus.port, motors)
    with pytest.raises(RuntimeError, match="Missing motor IDs"):
        robot.connect()
    robot.port_handler.closePort()
