"""Named CANopen object-dictionary indexes and COB-ids (CiA 301 / CiA 402).

One place for the numbers the master (``protocols/cia402.py``), the emulated drive
(``emulator/cia402.py``), ``--check`` and e-stop use; no bare hex elsewhere.
"""
from __future__ import annotations

# -- COB-ids (predefined connection set, 11-bit) ------------------------------------------
NMT = 0x000
SYNC = 0x080


def emcy(node: int) -> int:
    return 0x080 + node


def tpdo(n: int, node: int) -> int:
    """TPDO ``n`` (1..4) of ``node`` (drive -> master)."""
    return 0x080 + 0x100 * n + node


def rpdo(n: int, node: int) -> int:
    """RPDO ``n`` (1..4) of ``node`` (master -> drive)."""
    return 0x100 + 0x100 * n + node


def sdo_tx(node: int) -> int:
    """SDO response (drive -> master)."""
    return 0x580 + node


def sdo_rx(node: int) -> int:
    """SDO request (master -> drive)."""
    return 0x600 + node


def heartbeat(node: int) -> int:
    """NMT error control (heartbeat / boot-up) of ``node``."""
    return 0x700 + node


def node_of(cob_id: int) -> int:
    return cob_id & 0x7F


# -- NMT commands ---------------------------------------------------------------------------
NMT_START = 0x01
NMT_STOP = 0x02
NMT_PRE_OPERATIONAL = 0x80
NMT_RESET_NODE = 0x81
NMT_RESET_COMMUNICATION = 0x82
HEARTBEAT_BOOTUP = 0x00
HEARTBEAT_OPERATIONAL = 0x05

# -- CiA 301 communication objects --------------------------------------------------------
COMM_CYCLE_PERIOD = 0x1006        # µs
IDENTITY = 0x1018                 # :1 vendor, :2 product, :3 revision, :4 serial
CONSUMER_HEARTBEAT = 0x1016       # :1 = master node id << 16 | time ms
PRODUCER_HEARTBEAT = 0x1017       # ms
RPDO_COMM = 0x1400                # + n - 1
RPDO_MAP = 0x1600
TPDO_COMM = 0x1800
TPDO_MAP = 0x1A00

# -- CiA 402 drive profile --------------------------------------------------------------------
ERROR_CODE = 0x603F
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
QUICK_STOP_OPTION = 0x605A
MODES_OF_OPERATION = 0x6060
MODES_DISPLAY = 0x6061
POSITION_ACTUAL = 0x6064
VELOCITY_ACTUAL = 0x606C
TARGET_TORQUE = 0x6071
MAX_TORQUE = 0x6072               # per mille of rated torque
RATED_TORQUE = 0x6076             # mN m
TORQUE_ACTUAL = 0x6077
MAX_PROFILE_VELOCITY = 0x607F     # inc/s
PROFILE_ACCELERATION = 0x6083
QUICK_STOP_DECELERATION = 0x6085
POSITION_ENCODER_RESOLUTION = 0x608F  # :1 increments per revolution
TARGET_VELOCITY = 0x60FF

MODE_PROFILE_VELOCITY = 3
MODE_CYCLIC_SYNC_TORQUE = 10

#: the process data the master maps (index order = byte order in the PDO)
RPDO1_VELOCITY = (CONTROLWORD, TARGET_VELOCITY)
RPDO1_TORQUE = (CONTROLWORD, TARGET_TORQUE)
TPDO1 = (STATUSWORD, POSITION_ACTUAL)
TPDO2 = (VELOCITY_ACTUAL, TORQUE_ACTUAL)
