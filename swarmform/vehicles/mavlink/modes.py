"""Flight-mode encodings of HEARTBEAT.custom_mode for ArduCopter and PX4.

ArduCopter: custom_mode is the mode number (STABILIZE 0, GUIDED 4, LOITER 5, RTL 6, LAND 9,
BRAKE 17); set with MAV_CMD_DO_SET_MODE(param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 = mode).

PX4 (px4_custom_mode union): main_mode in bits 16-23, sub_mode in bits 24-31 (bytes 2 and 3 of the
little-endian uint32). OFFBOARD = main 6; AUTO = main 4 with sub TAKEOFF 2, LOITER 3 (Hold),
MISSION 4, RTL 5, LAND 6. Set with MAV_CMD_DO_SET_MODE(param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
param2 = main_mode, param3 = sub_mode).
"""

from __future__ import annotations

from enum import IntEnum


class CopterMode(IntEnum):
    STABILIZE = 0
    GUIDED = 4
    LOITER = 5
    RTL = 6
    LAND = 9
    BRAKE = 17


class Px4MainMode(IntEnum):
    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7


class Px4AutoSubMode(IntEnum):
    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """Pack PX4 main/sub mode into HEARTBEAT.custom_mode."""
    if not (0 <= main_mode <= 255 and 0 <= sub_mode <= 255):
        raise ValueError(f"PX4 modes are bytes (main={main_mode}, sub={sub_mode})")
    return (main_mode << 16) | (sub_mode << 24)


def px4_decode(custom_mode: int) -> tuple[int, int]:
    """(main_mode, sub_mode) of a PX4 HEARTBEAT.custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


PX4_OFFBOARD: int = px4_custom_mode(Px4MainMode.OFFBOARD)
PX4_AUTO_LOITER: int = px4_custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.LOITER)
PX4_AUTO_LAND: int = px4_custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.LAND)
PX4_AUTO_TAKEOFF: int = px4_custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.TAKEOFF)


def px4_mode_name(custom_mode: int) -> str:
    main, sub = px4_decode(custom_mode)
    try:
        main_name = Px4MainMode(main).name
    except ValueError:
        return f"PX4_{main}_{sub}"
    if main == Px4MainMode.AUTO:
        try:
            return f"AUTO_{Px4AutoSubMode(sub).name}"
        except ValueError:
            return f"AUTO_{sub}"
    return main_name


def copter_mode_name(custom_mode: int) -> str:
    try:
        return CopterMode(custom_mode).name
    except ValueError:
        return f"MODE_{custom_mode}"
