"""Codec of the truck link: round trips, corruption, bad values, the spec's tables."""

import math
import re
import struct
from dataclasses import replace
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from palletrack import control
from palletrack.link import codec
from palletrack.link.codec import LAYOUT, SIZES, decode, encode, seal
from palletrack.link.messages import (
    RANGES,
    U64_MAX,
    ForkCommand,
    LinkPhase,
    MessageType,
    ProtocolError,
    TruckState,
    TruckStatus,
)

PROTOCOL_MD = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"

u64 = st.integers(0, U64_MAX)


def in_range(name):
    lo, hi = RANGES[name]
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False, allow_subnormal=True)


statuses = st.integers(0, (1 << len(TruckStatus)) - 1).map(TruckStatus)
truck_states = st.builds(
    TruckState,
    seq=u64,
    sender_ns=u64,
    reach=in_range("reach"),
    fork_height=in_range("fork_height"),
    tilt=in_range("tilt"),
    odometry=in_range("odometry"),
    limit_switch=st.booleans(),
    status=statuses,
)
fork_commands = st.builds(
    ForkCommand,
    seq=u64,
    sender_ns=u64,
    lift_velocity=in_range("lift_velocity"),
    tilt_reference=in_range("tilt_reference"),
    drive_velocity=in_range("drive_velocity"),
    phase=st.sampled_from(LinkPhase),
    stop=st.booleans(),
)
messages = st.one_of(truck_states, fork_commands)


def field(msg_type, name):
    (f,) = [f for f in LAYOUT[msg_type] if f.name == name]
    return f


def patched(packet: bytes, msg_type, name, raw: bytes) -> bytes:
    """``packet`` with field ``name`` replaced by ``raw`` and the CRC recomputed."""
    f = field(msg_type, name)
    assert len(raw) == f.size
    body = packet[: f.offset] + raw + packet[f.offset + f.size : -codec.CRC_SIZE]
    return seal(body)


def float_bits(x: float) -> bytes:
    return struct.pack("<d", x)


def rejects(data: bytes) -> str:
    with pytest.raises(ProtocolError) as e:
        decode(data)
    return e.value.code


# --- round trips -------------------------------------------------------------------------
@given(messages)
def test_every_valid_message_round_trips_bit_exact(msg):
    data = encode(msg)
    assert len(data) == SIZES[msg.TYPE]
    back = decode(data)
    assert type(back) is type(msg) and back == msg
    for name in msg.FLOATS:  # == says 0.0 == -0.0; the bits must match too
        assert float_bits(getattr(back, name)) == float_bits(getattr(msg, name)), name
    assert encode(back) == data


def test_sizes_and_header():
    assert codec.HEADER_SIZE == 24
    assert SIZES == {MessageType.TRUCK_STATE: 68, MessageType.FORK_COMMAND: 56}
    for t, fields in LAYOUT.items():  # contiguous, no hidden padding, CRC last
        ends = [f.offset + f.size for f in fields]
        assert [f.offset for f in fields[1:]] == ends[:-1]
        assert fields[-1].name == "crc" and ends[-1] == SIZES[t]
        assert all(f.offset % 8 == 0 for f in fields if f.ctype in ("f64", "u64"))


def test_crc_is_crc32_iso_hdlc():
    assert codec.crc32(b"123456789") == 0xCBF43926


def test_link_phase_mirrors_control_phase():
    assert [p.name for p in LinkPhase] == [p.name for p in control.Phase]


# --- corruption --------------------------------------------------------------------------
def expected_flip_code(offset: int) -> str:
    if offset < 4:
        return "magic"
    return {4: "version", 5: "type"}.get(offset, "crc")


@settings(max_examples=40)
@given(messages)
def test_every_single_bit_flip_is_rejected(msg):
    data = bytearray(encode(msg))
    for bit in range(len(data) * 8):
        data[bit // 8] ^= 1 << (bit % 8)
        assert rejects(bytes(data)) == expected_flip_code(bit // 8), bit
        data[bit // 8] ^= 1 << (bit % 8)


@given(messages, st.data())
def test_multi_bit_errors_are_rejected(msg, data):
    # CRC-32 has Hamming distance 5 at these lengths: every error of up to 4 bits is caught
    packet = bytearray(encode(msg))
    bits = data.draw(st.sets(st.integers(0, len(packet) * 8 - 1), min_size=2, max_size=4))
    for bit in bits:
        packet[bit // 8] ^= 1 << (bit % 8)
    rejects(bytes(packet))


@given(messages, st.data())
def test_truncated_and_extended_packets_are_rejected(msg, data):
    packet = encode(msg)
    cut = data.draw(st.integers(0, len(packet) - 1))
    assert rejects(packet[:cut]) == "size"
    extra = data.draw(st.binary(min_size=1, max_size=64))
    assert rejects(packet + extra) == "size"


@given(st.binary(max_size=128))
def test_random_bytes_are_rejected(data):
    rejects(data)


@given(messages, st.binary(min_size=4, max_size=4))
def test_wrong_magic(msg, magic):
    if magic == codec.MAGIC:
        return
    assert rejects(magic + encode(msg)[4:]) == "magic"


@pytest.mark.parametrize("version", [0, 2, 255])
def test_wrong_version(version):
    packet = encode(replace(example_command()))
    assert rejects(patched(packet, MessageType.FORK_COMMAND, "version", bytes([version]))) == "version"


@pytest.mark.parametrize("type_code", [0, 3, 255])
def test_unknown_type(type_code):
    packet = encode(example_state())
    assert rejects(patched(packet, MessageType.TRUCK_STATE, "type", bytes([type_code]))) == "type"


def test_type_of_the_other_message_is_a_size_error():
    packet = encode(example_state())
    assert rejects(patched(packet, MessageType.TRUCK_STATE, "type", bytes([2]))) == "size"


# --- bad values behind a valid CRC -------------------------------------------------------
FLOAT_FIELDS = [(MessageType.TRUCK_STATE, n) for n in TruckState.FLOATS] + [
    (MessageType.FORK_COMMAND, n) for n in ForkCommand.FLOATS
]
NONFINITE = [
    float_bits(math.nan),
    float_bits(-math.nan),
    float_bits(math.inf),
    float_bits(-math.inf),
    bytes.fromhex("0100000000 00f07f".replace(" ", "")),  # a signalling NaN
    bytes.fromhex("ffffffffffffffff"),
]


def template(msg_type):
    return encode(example_state() if msg_type is MessageType.TRUCK_STATE else example_command())


@pytest.mark.parametrize("msg_type,name", FLOAT_FIELDS)
@pytest.mark.parametrize("raw", NONFINITE, ids=lambda b: b.hex())
def test_nonfinite_values_are_rejected(msg_type, name, raw):
    assert rejects(patched(template(msg_type), msg_type, name, raw)) == "nonfinite"


@pytest.mark.parametrize("msg_type,name", FLOAT_FIELDS)
@settings(max_examples=30)
@given(st.data())
def test_out_of_range_values_are_rejected(msg_type, name, data):
    lo, hi = RANGES[name]
    value = data.draw(
        st.one_of(st.floats(max_value=lo, exclude_max=True), st.floats(min_value=hi, exclude_min=True)).filter(
            math.isfinite
        )
    )
    assert rejects(patched(template(msg_type), msg_type, name, float_bits(value))) == "range"
    with pytest.raises(ProtocolError) as e:  # nor can such a message be built to send
        replace(example_state() if msg_type is MessageType.TRUCK_STATE else example_command(), **{name: value})
    assert e.value.code == "range"


@pytest.mark.parametrize("msg_type,name", FLOAT_FIELDS)
def test_range_bounds_are_inclusive(msg_type, name):
    for bound in RANGES[name]:
        assert getattr(decode(patched(template(msg_type), msg_type, name, float_bits(bound))), name) == bound


@pytest.mark.parametrize(
    "msg_type,name,raw",
    [
        (MessageType.FORK_COMMAND, "phase", bytes([6])),
        (MessageType.FORK_COMMAND, "phase", bytes([255])),
        (MessageType.FORK_COMMAND, "stop", bytes([2])),
        (MessageType.FORK_COMMAND, "reserved_body", b"\0\1"),
        (MessageType.FORK_COMMAND, "reserved_header", b"\1\0"),
        (MessageType.TRUCK_STATE, "limit_switch", bytes([255])),
        (MessageType.TRUCK_STATE, "status", struct.pack("<I", 1 << 7)),
        (MessageType.TRUCK_STATE, "status", struct.pack("<I", 1 << 31)),
        (MessageType.TRUCK_STATE, "reserved_body", b"\0\0\x80"),
    ],
)
def test_invalid_enum_flag_and_reserved_bytes_are_rejected(msg_type, name, raw):
    assert rejects(patched(template(msg_type), msg_type, name, raw)) == "field"


def test_messages_check_themselves():
    with pytest.raises(ProtocolError, match="nonfinite"):
        replace(example_command(), lift_velocity=math.nan)
    with pytest.raises(ProtocolError, match="range"):
        replace(example_command(), seq=-1)
    with pytest.raises(ProtocolError, match="range"):
        replace(example_state(), sender_ns=2**64)
    with pytest.raises(ProtocolError, match="field"):
        replace(example_state(), limit_switch=1)
    with pytest.raises(ProtocolError, match="field"):
        replace(example_command(), phase=7)
    with pytest.raises(ValueError, match="unknown ProtocolError code"):
        ProtocolError("nope", "")


def test_stops_motion():
    cmd = example_command()
    assert not cmd.stops_motion
    assert replace(cmd, stop=True).stops_motion
    assert replace(cmd, phase=LinkPhase.HALTED).stops_motion
    assert replace(cmd, phase=LinkPhase.DONE).stops_motion


# --- the spec ----------------------------------------------------------------------------
def example_state() -> TruckState:
    """The worked example of docs/protocol.md."""
    return TruckState(
        seq=1234,
        sender_ns=5_000_000_000,
        reach=0.25,
        fork_height=1.5,
        tilt=-0.0625,
        odometry=12.5,
        limit_switch=True,
        status=TruckStatus(0),
    )


def example_command() -> ForkCommand:
    return ForkCommand(
        seq=42,
        sender_ns=5_010_000_000,
        lift_velocity=-0.05,
        tilt_reference=-0.0625,
        drive_velocity=0.0,
        phase=LinkPhase.LOWERING,
        stop=False,
    )


def spec_section(title: str) -> str:
    text = PROTOCOL_MD.read_text()
    m = re.search(rf"^#+ {re.escape(title)}\n(.*?)(?=^#+ |\Z)", text, re.S | re.M)
    assert m, f"no section {title!r} in {PROTOCOL_MD}"
    return m.group(1)


def spec_table(title: str) -> list[list[str]]:
    """Rows of the layout table in a section: offset, size, type, field, unit, valid values."""
    rows = []
    for line in spec_section(title).splitlines():
        cells = [c.strip().strip("`") for c in line.strip().strip("|").split("|")]
        if len(cells) == 6 and cells[0].isdigit():
            rows.append(cells)
    return rows


@pytest.mark.parametrize(
    "title,msg_type", [("TruckState", MessageType.TRUCK_STATE), ("ForkCommand", MessageType.FORK_COMMAND)]
)
def test_spec_layout_tables_match_the_codec(title, msg_type):
    rows = spec_table(title)
    assert [(int(r[0]), int(r[1]), r[2], r[3]) for r in rows] == [
        (f.offset, f.size, f.ctype, f.name) for f in LAYOUT[msg_type]
    ]
    for _, _, _, name, _, valid in rows:
        if name in RANGES:
            lo, hi = re.match(r"\[([^,]+), ([^\]]+)\]", valid).groups()
            assert (float(lo), float(hi)) == RANGES[name], name


def test_spec_header_table_matches_the_codec():
    rows = spec_table("Header (24 bytes, both messages)")
    header = LAYOUT[MessageType.TRUCK_STATE][: len(rows)]
    assert [(int(r[0]), int(r[1]), r[2], r[3]) for r in rows] == [(f.offset, f.size, f.ctype, f.name) for f in header]
    assert header[-1].offset + header[-1].size == codec.HEADER_SIZE


@pytest.mark.parametrize("msg", [example_state(), example_command()], ids=["TruckState", "ForkCommand"])
def test_spec_worked_examples_decode(msg):
    section = spec_section("Worked example")
    blocks = re.findall(r"```text\n(.*?)```", section, re.S)
    packets = [bytes.fromhex(re.sub(r"^\s*\d+:", "", b, flags=re.M).replace("\n", " ")) for b in blocks]
    assert encode(msg) in packets
    assert decode(encode(msg)) == msg
