import can
from dbc.diag.dtc import format_dtc
from hil_bench.diag import open_tester

bus = can.Bus(interface="udp_multicast", channel="239.74.163.2", fd=True)
with open_tester(bus, node="EM_INV") as client:    # the inverter: INV_DiagRequest 0x7E2 / INV_DiagResponse 0x7EA
    print(client.tester_present().positive)
    print(client.read_data_by_identifier([0xF187, 0xF18C]).service_data.values)
    print("DTCs:", client.get_number_of_dtc_by_status_mask(0xFF).service_data.dtc_count)
    for dtc in client.get_dtc_by_status_mask(0xAF).service_data.dtcs:
        print(format_dtc(dtc.id), f"status 0x{dtc.status.get_byte_as_int():02X}")
    (ext,) = client.get_dtc_extended_data_by_dtc_number(0x0A7896, record_number=1).service_data.dtcs[0].extended_data
    print("occurrences, aging, failed cycles:", list(ext.raw_data))
bus.shutdown()
