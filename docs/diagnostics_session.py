import can
from hil_bench.diag import open_tester
from tcu.diag.dtc import format_dtc

bus = can.Bus(interface="udp_multicast", channel="239.74.163.2", fd=True)
with open_tester(bus) as client:
    client.change_session(3)                       # extended session
    for dtc in client.get_dtc_by_status_mask(0xAF).service_data.dtcs:
        print(format_dtc(dtc.id), f"status 0x{dtc.status.get_byte_as_int():02X}")
    (gear,) = client.get_dtc_snapshot_by_dtc_number(0x170664, record_number=1).service_data.dtcs
    print({f"0x{s.did:04X}": s.data for s in gear.snapshots})
    (ext,) = client.get_dtc_extended_data_by_dtc_number(0x170664, record_number=1).service_data.dtcs[0].extended_data
    print("occurrences, aging, failed cycles:", list(ext.raw_data))
    print(client.read_data_by_identifier([0xF190, 0xD101, 0xD103, 0xD104]).service_data.values)
bus.shutdown()
