"""ROBOTIS's Dynamixel SDK (Protocol 1.0 handler) as the host against the HIL's servos.

Usage: robotis_sdk_dxl1.py PORT BAUD. Checks, for IDs 1 and 2: the ping and the model number
at address 0; the shipped return delay; wheel mode written and read back; a Sync Write of
Moving Speed, then Bulk Reads of Present Position + Speed (bulkReadTx/readRx directly:
GroupBulkRead is broken under 1.0 in dynamixel-sdk 4.1.0) in which each servo turns the
commanded way. Prints one line per check; exits 1 on the first failure.
"""
import sys
import time

from dynamixel_sdk import GroupSyncWrite, PortHandler, PacketHandler, COMM_SUCCESS

port_name, baud = sys.argv[1], int(sys.argv[2])
port = PortHandler(port_name)
if not port.openPort() or not port.setBaudRate(baud):
    print(f"cannot open {port_name} at {baud}")
    sys.exit(1)
ph = PacketHandler(1.0)
MODELS = {1: 310, 2: 29}  # MX-64, MX-28 (stock firmware)


def check(ok, what):
    print(("ok   " if ok else "FAIL ") + what)
    if not ok:
        sys.exit(1)


for dxl_id, model in MODELS.items():
    m, res, err = ph.ping(port, dxl_id)
    check(res == COMM_SUCCESS and err == 0, f"ping {dxl_id}: result {res}, error {err}")
    m0, res, err = ph.read2ByteTxRx(port, dxl_id, 0)
    check(res == COMM_SUCCESS and m0 == model and m == model, f"model of {dxl_id}: {m0} (ping {m})")
    rd, res, err = ph.read1ByteTxRx(port, dxl_id, 5)
    check(res == COMM_SUCCESS and rd == 250, f"return delay of {dxl_id}: {rd} (500 us)")
    # Wheel mode, the safe way: torque off, Moving Speed 0, then both angle limits 0.
    for addr, size, value in [(24, 1, 0), (32, 2, 0), (6, 2, 0), (8, 2, 0), (24, 1, 1)]:
        w = ph.write1ByteTxRx if size == 1 else ph.write2ByteTxRx
        res, err = w(port, dxl_id, addr, value)
        check(res == COMM_SUCCESS and err == 0, f"write {value} at {addr} of {dxl_id}")
    cw, _, _ = ph.read2ByteTxRx(port, dxl_id, 6)
    ccw, _, _ = ph.read2ByteTxRx(port, dxl_id, 8)
    check(cw == 0 and ccw == 0, f"wheel mode of {dxl_id} read back: CW {cw}, CCW {ccw}")

# ID 1 counter-clockwise (Present Position increasing), ID 2 clockwise (bit 10).
sync = GroupSyncWrite(port, ph, 32, 2)
sync.addParam(1, [100, 0])
sync.addParam(2, [(1024 + 100) & 0xFF, (1024 + 100) >> 8])
check(sync.txPacket() == COMM_SUCCESS, "sync write of Moving Speed")


def bulk():
    res = ph.bulkReadTx(port, [4, 1, 36, 4, 2, 36], 6)
    check(res == COMM_SUCCESS, f"bulk read sent: {res}")
    out = {}
    for dxl_id in (1, 2):
        data, res, err = ph.readRx(port, dxl_id, 4)
        check(res == COMM_SUCCESS and len(data) == 4, f"bulk read status of {dxl_id}: {res}")
        pos = data[0] | data[1] << 8
        raw = data[2] | data[3] << 8
        speed = -(raw & 1023) if raw & 1024 else raw & 1023
        out[dxl_id] = (pos, speed)
    return out


a = bulk()
time.sleep(0.3)
b = bulk()
turned = {i: ((b[i][0] - a[i][0] + 2048) % 4096) - 2048 for i in (1, 2)}
check(turned[1] > 50 and b[1][1] > 0, f"servo 1 turned +{turned[1]} ticks, speed {b[1][1]}")
check(turned[2] < -50 and b[2][1] < 0, f"servo 2 turned {turned[2]} ticks, speed {b[2][1]}")
sync = GroupSyncWrite(port, ph, 32, 2)
sync.addParam(1, [0, 0])
sync.addParam(2, [0, 0])
sync.txPacket()
port.closePort()
print("all checks passed")
