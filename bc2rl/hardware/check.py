"""``robot check``: every servo of a setup pinged and read, one row each, and what is wrong.

It reads only (no torque, no motion), through dynamixel-sdk at the setup's baud rate; where no
servo answers it looks for them at the other baud rates, so a wrong rate is named as such.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.motors.dynamixel.tables import MODEL_NUMBER_TABLE, X_SERIES_CONTROL_TABLE

from bc2rl.hardware.openmanipulator_x import (MODEL, describe_hardware_error, from_ticks, limits, port_handler,
                                             to_ticks)
from bc2rl.hardware.setup import BAUD_RATES, Setup

EXPECTED_MODEL = MODEL_NUMBER_TABLE[MODEL]  # 1020, XM430-W350
#: The XM430-W350's operating ranges (e-manual): input voltage (V) and the temperature that is a fault (°C).
VOLTAGE_RANGE = (10.0, 14.8)
HOT = 70
MODES = {0: "current", 1: "velocity", 3: "position", 4: "extended position", 5: "current-based position", 16: "PWM"}


@dataclass
class CheckReport:
    rows: list[dict] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems


def _servos(setup: Setup) -> dict[str, int]:
    servos = dict(setup.arm.ids)
    s = setup.valve.sensor
    if s.type == "dynamixel" and s.port in (None, setup.arm.port):
        servos["valve"] = s.id
    return servos


def check_setup(setup: Setup) -> CheckReport:
    """Ping and read every servo of ``setup``'s arm bus (and a valve encoder on it)."""
    import dynamixel_sdk as dxl

    report = CheckReport()
    port = port_handler(setup.arm.port, setup.arm.latency_timer_ms)
    packets = dxl.PacketHandler(2.0)
    port.baudrate = setup.arm.baudrate
    try:
        opened = port.openPort()
    except Exception:  # pyserial raises for a missing device
        opened = False
    if not opened:
        report.problems.append(f"cannot open {setup.arm.port}: check the port (`lerobot-find-port`) and its permissions")
        return report
    try:
        servos = _servos(setup)
        answered = {}
        for name, i in servos.items():
            model, comm, _ = packets.ping(port, i)
            if comm == dxl.COMM_SUCCESS:
                answered[name] = model
        if not answered:
            report.problems.append(_no_answer(port, packets, setup))
            return report
        for name, i in servos.items():
            if name not in answered:
                report.problems.append(f"servo ID {i} ({name}) does not answer at {setup.arm.baudrate} baud on "
                                       f"{setup.arm.port}: check its cable and its ID")
                continue
            report.rows.append(_read_servo(port, packets, name, i, answered[name], report))
    finally:
        port.closePort()
    return report


def _read(port, packets, i: int, register: str) -> int | None:
    address, size = X_SERIES_CONTROL_TABLE[register]
    fn = {1: packets.read1ByteTxRx, 2: packets.read2ByteTxRx, 4: packets.read4ByteTxRx}[size]
    value, comm, _ = fn(port, i, address)
    if comm != 0:
        return None
    if size == 4 and value >= 2**31:
        value -= 2**32
    return value


def _read_servo(port, packets, name: str, i: int, model: int, report: CheckReport) -> dict:
    values = {reg: _read(port, packets, i, reg) for reg in (
        "Firmware_Version", "Present_Input_Voltage", "Present_Temperature", "Operating_Mode", "Drive_Mode",
        "Min_Position_Limit", "Max_Position_Limit", "Hardware_Error_Status", "Torque_Enable", "Present_Position")}
    row = {"name": name, "id": i, "model": model, **values}
    if model != EXPECTED_MODEL:
        report.problems.append(f"servo ID {i} ({name}) is model {model}, not {EXPECTED_MODEL} (XM430-W350): "
                               "an OpenManipulator-X has XM430-W350 servos; check the IDs")
    if None in values.values():
        report.problems.append(f"servo ID {i} ({name}) answers a ping but not every read: check its firmware")
        return row
    volts = values["Present_Input_Voltage"] / 10
    if not VOLTAGE_RANGE[0] <= volts <= VOLTAGE_RANGE[1]:
        report.problems.append(f"servo ID {i} ({name}) has {volts:.1f} V: the XM430 needs 10.0–14.8 V (the "
                               "OpenManipulator-X's 12 V supply)")
    if values["Present_Temperature"] >= HOT:
        report.problems.append(f"servo ID {i} ({name}) is at {values['Present_Temperature']} °C: let it cool")
    if values["Hardware_Error_Status"]:
        report.problems.append(f"servo ID {i} ({name}) reports {describe_hardware_error(values['Hardware_Error_Status'])}:"
                               " power-cycle the arm after finding the cause")
    if name != "valve":
        lo, hi = (to_ticks(name, v) for v in limits()[name])
        if (values["Min_Position_Limit"], values["Max_Position_Limit"]) != (max(0, min(lo, hi)), min(4095, max(lo, hi))):
            report.notes.append(f"{name}: position limits {values['Min_Position_Limit']}..{values['Max_Position_Limit']}"
                                " are not the URDF's yet: `robot calibrate` writes them")
        row["angle"] = from_ticks(name, values["Present_Position"])
    return row


def _no_answer(port, packets, setup: Setup) -> str:
    """Why no servo answered: another baud rate, or nothing on the bus."""
    import dynamixel_sdk as dxl

    for baud in sorted(BAUD_RATES, key=lambda b: (b != 1_000_000, b != 57_600, b)):  # the likeliest first
        if baud == setup.arm.baudrate:
            continue
        port.setBaudRate(baud)
        found, comm = packets.broadcastPing(port)
        if comm == dxl.COMM_SUCCESS and found:
            ids = ", ".join(str(i) for i in sorted(found))
            return (f"no servo answers at {setup.arm.baudrate} baud on {setup.arm.port}, but IDs {ids} answer at "
                    f"{baud}: set arm.baudrate to {baud} or set the servos' baud rate (`lerobot-setup-motors`)")
    return (f"no servo answers on {setup.arm.port} at any baud rate: check the 12 V supply and the cable "
            "(servos from the factory are ID 1 at 57,600 baud: set their IDs with `lerobot-setup-motors`)")


def format_row(row: dict) -> list[str]:
    """The table's cells for one servo."""
    mode = MODES.get(row.get("Operating_Mode"), str(row.get("Operating_Mode")))
    angle = f"{row['angle']:+.3f}" if "angle" in row else "–"
    volts = row.get("Present_Input_Voltage")
    return [row["name"], str(row["id"]), str(row["model"]), str(row.get("Firmware_Version")),
            "–" if volts is None else f"{volts / 10:.1f}", str(row.get("Present_Temperature")), mode,
            f"{row.get('Min_Position_Limit')}..{row.get('Max_Position_Limit')}", "on" if row.get("Torque_Enable") else "off",
            angle, "–" if not row.get("Hardware_Error_Status") else f"0x{row['Hardware_Error_Status']:02x}"]


COLUMNS = ["servo", "ID", "model", "firmware", "volts", "°C", "mode", "limits (ticks)", "torque", "angle", "error"]
