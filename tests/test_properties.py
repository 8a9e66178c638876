"""Generated inputs (Hypothesis) for what reads bytes and text from outside: the Protocol 2.0 packets the
emulator and the driver exchange, the serial valve sensor's lines, the setup file, and a dataset's files
cut short or overwritten. Nothing may fail other than with the documented error."""

from __future__ import annotations

import math
from dataclasses import asdict

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bc2rl.hardware.protocol import HEADER, PacketParser, crc16, encode_packet, stuff, unstuff
from bc2rl.hardware.setup import SetupError, parse_setup
from bc2rl.hardware.valve_sensor import parse_line

#: Enough cases to find the edges, few enough for the suite (each test well under a few seconds).
FAST = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])

ids = st.integers(0, 0xFD)
instructions = st.integers(0, 0xFF)
params = st.binary(max_size=64) | st.lists(st.sampled_from([0xFF, 0xFD, 0x00]), max_size=32).map(bytes)


def _chunks(data: bytes, cuts: list[int]) -> list[bytes]:
    points = sorted({c % (len(data) + 1) for c in cuts})
    return [data[a:b] for a, b in zip([0, *points], [*points, len(data)])]


@FAST
@given(params)
def test_byte_stuffing_is_undone_exactly(region):
    assert unstuff(stuff(region)) == region
    assert HEADER not in stuff(region)[1:] or HEADER not in region  # stuffing leaves no header inside a packet


@FAST
@given(ids, instructions, params, st.lists(st.integers(0, 200), max_size=6))
def test_a_packet_arrives_whole_however_the_bytes_are_split(dxl_id, instruction, body, cuts):
    packet = encode_packet(dxl_id, instruction, body)
    parser, got = PacketParser(), []
    for chunk in _chunks(packet, cuts):
        got += parser.feed(chunk)
    assert [(p.id, p.instruction, p.params, p.crc_ok) for p in got] == [(dxl_id, instruction, body, True)]
    assert parser.pending == 0


@FAST
@given(st.binary(max_size=200), ids, instructions, params, st.binary(max_size=50))
def test_garbage_around_a_packet_never_breaks_the_parser(noise, dxl_id, instruction, body, tail):
    parser = PacketParser()
    got = parser.feed(noise) + parser.feed(encode_packet(dxl_id, instruction, body)) + parser.feed(tail)
    for p in got:  # whatever it returns is a packet whose CRC held, or one it says failed
        assert 0 <= p.id <= 0xFF and isinstance(p.params, bytes)
    if HEADER[:1] not in noise and HEADER[:1] not in tail:  # noise that cannot start a header: the packet survives
        assert (dxl_id, instruction, body) in [(p.id, p.instruction, p.params) for p in got if p.crc_ok]


@FAST
@given(ids, instructions, params, st.integers(0, 10_000), st.integers(1, 255))
def test_a_corrupted_byte_is_never_taken_for_a_good_packet(dxl_id, instruction, body, where, flip):
    packet = bytearray(encode_packet(dxl_id, instruction, body))
    i = where % len(packet)
    packet[i] ^= flip
    got = PacketParser().feed(bytes(packet))
    for p in got:
        if p.crc_ok:  # a packet taken as good checks: its bytes are an encoding with a valid CRC
            again = encode_packet(p.id, p.instruction, p.params)
            assert crc16(again[:-2]) == again[-2] | (again[-1] << 8)
            assert (p.id, p.instruction, p.params) != (dxl_id, instruction, body) or i < 4 and bytes(packet[4:]) == \
                encode_packet(dxl_id, instruction, body)[4:]


@FAST
@given(st.text(max_size=40) | st.sampled_from(["nan", "inf", "-inf", " 12.5 ", "angle 3", "1e999", "NaN deg"]))
def test_a_serial_line_gives_a_finite_angle_or_none(line):
    value = parse_line(line)
    assert value is None or (isinstance(value, float) and math.isfinite(value))


scalars = st.none() | st.booleans() | st.integers(-10**6, 10**7) | st.floats(allow_nan=True) | st.text(max_size=12)
values = st.recursive(scalars, lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner,
                                                                                            max_size=4), max_leaves=8)
ARM_KEYS = ["port", "id", "baudrate", "ids", "max_step", "settle_timeout", "gripper_current", "grip_current",
            "release_on_disconnect", "calibration_dir", "latency_timer_ms"]
VALVE_KEYS = ["axle", "handle_length", "handle_radius", "axle_radius", "sensor", "angle_tolerance_deg"]


@FAST
@given(st.dictionaries(st.sampled_from(["arm", "valve", "other"]), st.dictionaries(
    st.sampled_from(ARM_KEYS + VALVE_KEYS), values, max_size=6) | values, max_size=3))
def test_any_setup_file_loads_or_is_refused_in_one_line(data):
    try:
        setup = parse_setup(data)
    except SetupError as e:
        assert "\n" not in str(e) and str(e)
        return

    def numbers(x):
        if isinstance(x, dict):
            return [n for v in x.values() for n in numbers(v)]
        if isinstance(x, (list, tuple)):
            return [n for v in x for n in numbers(v)]
        return [x] if isinstance(x, float) else []

    assert all(math.isfinite(n) for n in numbers(asdict(setup)))  # nothing a command could send as NaN


@FAST
@given(st.sampled_from(ARM_KEYS), st.floats(allow_nan=True, allow_infinity=True))
def test_a_setup_number_is_finite_or_refused(key, number):
    test_any_setup_file_loads_or_is_refused_in_one_line.hypothesis.inner_test({"arm": {key: number}})


def _files(root):
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())


@settings(max_examples=15, deadline=None, derandomize=True,  # the same files damaged on every run; LeRobot's open: 0.5 s
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(st.data())
def test_a_truncated_or_corrupted_dataset_reads_or_is_refused_in_one_line(expert_dataset, tmp_path_factory, data):
    """Any of a recorded dataset's files cut short or with bytes overwritten: the reader gives the frames
    or a DatasetError of one line, never another exception."""
    import shutil

    import numpy as np

    from bc2rl.datasets.lerobot_io import DatasetError, load_arrays, open_dataset

    source = expert_dataset("reach-valve", 2)
    files = _files(source)
    name = data.draw(st.sampled_from(files), label="file")
    root = tmp_path_factory.mktemp("damaged") / "ds"
    shutil.copytree(source, root)
    raw = (root / name).read_bytes()
    if data.draw(st.booleans(), label="truncate"):
        damaged = raw[:data.draw(st.integers(0, max(0, len(raw) - 1)), label="length")]
    else:
        at = data.draw(st.integers(0, max(0, len(raw) - 1)), label="at")
        damaged = raw[:at] + data.draw(st.binary(min_size=1, max_size=16), label="bytes") + raw[at + 16:]
    (root / name).write_bytes(damaged)
    try:
        arrays = load_arrays(open_dataset(root))
    except DatasetError as e:
        assert "\n" not in str(e).strip(), str(e)
    else:
        assert len({len(v) for v in arrays.values()}) == 1 and np.all(np.isfinite(arrays["action"]))
